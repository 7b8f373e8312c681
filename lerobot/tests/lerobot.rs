//! Import of the LeRobotDataset v3.0 fixtures that lerobot 0.4.4 itself wrote
//! (examples/python/make_lerobot_fixture.py), round trips through export, and every kind of
//! bad input giving an error that names the file and the fix.

use arrow_array::{Array, ArrayRef, Float32Array, ListArray, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use foresight_common::{Episode, EpisodeSource, EpisodeStep, StageEvent, StageEventKind};
use foresight_lerobot::{ExportOptions, ImportOptions, export, import};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures")
        .join(name)
}

/// A copy of a fixture to damage.
fn copy_fixture(name: &str) -> (tempfile::TempDir, PathBuf) {
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            let target = to.join(e.file_name());
            if e.file_type().unwrap().is_dir() {
                copy(&e.path(), &target);
            } else {
                std::fs::copy(e.path(), target).unwrap();
            }
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join(name);
    copy(&fixture(name), &root);
    (dir, root)
}

fn by_id(mut eps: Vec<Episode>) -> Vec<Episode> {
    eps.sort_by(|a, b| a.id.cmp(&b.id));
    eps
}

fn import_err(root: &Path, opts: &ImportOptions) -> String {
    match import(root, opts) {
        Ok(_) => panic!("import of {} succeeded", root.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn imports_the_basic_fixture_written_by_lerobot() {
    let got = import(&fixture("lerobot-v3-basic"), &ImportOptions::default()).unwrap();
    assert_eq!(got.fps, 10.0);
    assert_eq!(got.robot_type.as_deref(), Some("fixture_arm"));
    assert_eq!((got.obs_dim, got.action_dim), (4, 3));
    let lens: Vec<usize> = got.episodes.iter().map(|e| e.len()).collect();
    assert_eq!(lens, vec![5, 7, 6, 4]);
    assert_eq!(
        got.tasks,
        vec![
            (
                "pick up the red cube".to_string(),
                "pick_up_the_red_cube".to_string()
            ),
            ("open the drawer".to_string(), "open_the_drawer".to_string()),
        ]
    );
    for (i, ep) in got.episodes.iter().enumerate() {
        assert_eq!(ep.id, format!("lerobot-v3-basic-{i:06}"));
        assert_eq!(ep.seed, i as u64);
        assert_eq!(ep.control_hz, 10.0);
        assert_eq!(ep.num_stages, 1);
        let (task, text) = if i % 2 == 0 {
            ("pick_up_the_red_cube", "pick up the red cube")
        } else {
            ("open_the_drawer", "open the drawer")
        };
        assert_eq!((ep.task.as_str(), ep.instruction.as_str()), (task, text));
        assert_eq!(ep.source, EpisodeSource::Expert);
        // No stage column: unlabeled, as the labeler holds robot data without a source.
        assert!(ep.stage_events.is_empty() && ep.labels.is_none());
        for (t, s) in ep.steps.iter().enumerate() {
            let (e, t) = (i as f32, t as f32);
            assert_eq!(s.obs, vec![e, t, t / 2.0, -1.0]);
            assert_eq!(s.action, vec![t / 8.0, 2.0 * e, 1.5]);
            assert!(s.privileged.is_empty());
        }
    }
    // A known frame, spelled out: episode 2, frame 3.
    assert_eq!(got.episodes[2].steps[3].obs, vec![2.0, 3.0, 1.5, -1.0]);
    assert_eq!(got.episodes[2].steps[3].action, vec![0.375, 4.0, 1.5]);
    // The image feature is reported, not dropped silently.
    assert_eq!(got.skipped.len(), 1);
    assert_eq!(got.skipped[0].name, "observation.images.cam");
    assert_eq!(got.skipped[0].dtype, "image");
    assert_eq!(got.skipped[0].shape, vec![8, 8, 3]);
    assert!(
        got.skipped[0]
            .reason
            .contains("camera frames are not imported")
    );
    assert_eq!(got.stage_source, None);
    // Every imported episode passes the checks the learner applies to untrusted episodes.
    let limits = foresight_common::validate::EpisodeLimits::default();
    for ep in &got.episodes {
        foresight_common::validate::check_episode(ep, &limits, None, false).unwrap();
    }
    let mut ep = got.episodes[0].clone();
    assert_eq!(
        foresight_labeler::label_episode(&mut ep, None).unwrap(),
        foresight_labeler::label::LabelOutcome::NoSource
    );
}

#[test]
fn next_success_gives_stage_events_and_labels() {
    let got = import(&fixture("lerobot-v3-success"), &ImportOptions::default()).unwrap();
    assert_eq!(got.stage_source.as_deref(), Some("next.success"));
    assert!(got.skipped.is_empty());
    let lens: Vec<usize> = got.episodes.iter().map(|e| e.len()).collect();
    assert_eq!(lens, vec![6, 5, 8]);
    let entered = StageEvent {
        step: 0,
        stage: 0,
        kind: StageEventKind::Entered,
    };
    let completed = |step| StageEvent {
        step,
        stage: 0,
        kind: StageEventKind::Completed,
    };
    // next.success turns true at frame 3 of episode 0 and 5 of episode 2, never in episode 1.
    assert_eq!(got.episodes[0].stage_events, vec![entered, completed(3)]);
    assert_eq!(got.episodes[1].stage_events, vec![entered]);
    assert_eq!(got.episodes[2].stage_events, vec![entered, completed(5)]);
    let outcomes: Vec<bool> = got.episodes.iter().map(|e| e.is_success()).collect();
    assert_eq!(outcomes, vec![true, false, true]);
    // Every episode is labeled, the failed one with y = 0, and passes the learner's checks.
    let limits = foresight_common::validate::EpisodeLimits::default();
    for ep in &got.episodes {
        let mut ep = ep.clone();
        foresight_labeler::label_episode(&mut ep, None).unwrap();
        foresight_common::validate::check_episode(&ep, &limits, None, true).unwrap();
        let y = &ep.labels.as_ref().unwrap().y;
        let want = if ep.is_success() { 1.0 } else { 0.0 };
        assert!(y.iter().all(|&v| v == want), "{}: {y:?}", ep.id);
    }
}

fn round_trip(
    eps: &[Episode],
    opts: &ExportOptions,
) -> (Vec<Episode>, foresight_lerobot::Exported) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("export");
    let exported = export(eps, &out, opts).unwrap();
    let back = import(&out, &ImportOptions::default()).unwrap();
    (back.episodes, exported)
}

#[test]
fn import_export_import_is_the_identity() {
    for name in ["lerobot-v3-basic", "lerobot-v3-success"] {
        let first = import(&fixture(name), &ImportOptions::default()).unwrap();
        // Exported in another order (as `dataset export` reads them: by task, then id).
        let mut eps = first.episodes.clone();
        eps.sort_by(|a, b| (&a.task, &a.id).cmp(&(&b.task, &b.id)));
        let (back, exported) = round_trip(&eps, &ExportOptions::default());
        assert_eq!(by_id(back), by_id(first.episodes.clone()), "{name}");
        assert_eq!(exported.data_files.len(), 1);
        assert_eq!(exported.stage_columns, name.ends_with("success"));
        // A file per episode, two per chunk: several files in several chunk directories.
        let opts = ExportOptions {
            frames_per_file: 1,
            chunks_size: 2,
            ..Default::default()
        };
        let (back, exported) = round_trip(&eps, &opts);
        assert_eq!(by_id(back), by_id(first.episodes), "{name}, small files");
        assert_eq!(exported.data_files.len(), eps.len());
        assert!(
            exported
                .data_files
                .iter()
                .any(|f| f.starts_with("data/chunk-001")),
            "{:?}",
            exported.data_files
        );
    }
}

#[test]
fn simulator_episodes_keep_their_stages_and_labels() {
    let mut eps = vec![
        foresight_sim::expert_episode("cube_stack", 3),
        foresight_sim::autonomous_episode("cube_stack", 7),
    ];
    // One episode without events (e.g. robot data awaiting its annotation) stays unlabeled.
    let mut robot = eps[0].clone();
    robot.id = "robot-take-1".into();
    robot.stage_events.clear();
    eps.push(robot);
    let (back, exported) = round_trip(&eps, &ExportOptions::default());
    assert!(exported.stage_columns);
    assert!(
        exported
            .not_exported
            .iter()
            .any(|n| n.starts_with("privileged state (143 floats"))
    );
    for orig in &eps {
        let got = back.iter().find(|e| e.id == orig.id).unwrap();
        assert_eq!(
            (&got.task, &got.instruction, got.seed, &got.source),
            (&orig.task, &orig.instruction, orig.seed, &orig.source)
        );
        assert_eq!(got.control_hz, orig.control_hz);
        let strip = |e: &Episode| -> Vec<(Vec<f32>, Vec<f32>)> {
            e.steps
                .iter()
                .map(|s| (s.obs.clone(), s.action.clone()))
                .collect()
        };
        assert_eq!(strip(got), strip(orig));
        assert_eq!(got.stage_points(), orig.stage_points(), "{}", orig.id);
        if orig.stage_events.is_empty() {
            assert!(got.stage_events.is_empty());
            continue;
        }
        let labels = |e: &Episode| foresight_labeler::label::labels_from_events(e).unwrap();
        assert_eq!(labels(got), labels(orig), "{}", orig.id);
    }
}

#[test]
fn export_refuses_what_lerobot_cannot_hold() {
    let dir = tempfile::tempdir().unwrap();
    let base = import(&fixture("lerobot-v3-basic"), &ImportOptions::default())
        .unwrap()
        .episodes;
    let msg = |eps: &[Episode], out: &Path| {
        export(eps, out, &ExportOptions::default())
            .unwrap_err()
            .to_string()
    };
    let mut odd = base.clone();
    odd[1].control_hz = 12.5;
    assert!(msg(&odd, &dir.path().join("a")).contains("runs at 12.5 Hz"));
    let mut odd = base.clone();
    odd[2].steps[1].obs.push(0.0);
    assert!(msg(&odd, &dir.path().join("b")).contains("step 1 has obs 5 / action 3"));
    let mut odd = base.clone();
    odd[0].control_hz = 7.5;
    assert!(msg(&odd, &dir.path().join("c")).contains("whole number"));
    let mut odd = base.clone();
    odd[1].instruction = base[0].instruction.clone();
    assert!(msg(&odd, &dir.path().join("d")).contains("share the instruction"));
    std::fs::create_dir_all(dir.path().join("e")).unwrap();
    std::fs::write(dir.path().join("e/x"), "x").unwrap();
    assert!(msg(&base, &dir.path().join("e")).contains("not empty"));
    assert!(msg(&[], &dir.path().join("f")).contains("no episodes"));
}

#[test]
fn missing_info_json() {
    let (_d, root) = copy_fixture("lerobot-v3-basic");
    std::fs::remove_file(root.join("meta/info.json")).unwrap();
    let e = import_err(&root, &ImportOptions::default());
    assert!(e.contains("meta/info.json"), "{e}");
    assert!(
        e.contains("is not the root of a LeRobotDataset v3.0"),
        "{e}"
    );
    let e = import_err(&root.join("nowhere"), &ImportOptions::default());
    assert!(e.contains("no such directory"), "{e}");
}

#[test]
fn wrong_codebase_version() {
    let (_d, root) = copy_fixture("lerobot-v3-basic");
    let info = root.join("meta/info.json");
    let text = std::fs::read_to_string(&info).unwrap();
    std::fs::write(&info, text.replace("\"v3.0\"", "\"v2.1\"")).unwrap();
    let e = import_err(&root, &ImportOptions::default());
    assert!(e.contains("meta/info.json"), "{e}");
    assert!(
        e.contains("`codebase_version` is `v2.1`, expected `v3.0`"),
        "{e}"
    );
    assert!(e.contains("convert_dataset_v21_to_v30"), "{e}");
    std::fs::write(&info, "{not json").unwrap();
    let e = import_err(&root, &ImportOptions::default());
    assert!(e.contains("not valid JSON"), "{e}");
}

#[test]
fn unknown_features_name_the_candidates() {
    let root = fixture("lerobot-v3-basic");
    let opts = ImportOptions {
        obs_features: vec!["observation.joints".into()],
        ..Default::default()
    };
    let e = import_err(&root, &opts);
    assert!(e.contains("no feature `observation.joints`"), "{e}");
    assert!(e.contains("\"action\", \"observation.state\""), "{e}");
    let opts = ImportOptions {
        obs_features: vec!["observation.images.cam".into()],
        ..Default::default()
    };
    let e = import_err(&root, &opts);
    assert!(e.contains("must be a numeric vector"), "{e}");
    let opts = ImportOptions {
        num_stages: Some(3),
        ..Default::default()
    };
    let e = import_err(&fixture("lerobot-v3-success"), &opts);
    assert!(e.contains("--num-stages 3 disagrees"), "{e}");
}

/// The fixture's data file with one column replaced.
fn rewrite_data(
    root: &Path,
    column: &str,
    make: impl Fn(&ArrayRef) -> (Field, ArrayRef),
) -> PathBuf {
    let path = root.join("data/chunk-000/file-000.parquet");
    let reader = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&path).unwrap())
        .unwrap()
        .build()
        .unwrap();
    let batches: Vec<RecordBatch> = reader.map(|b| b.unwrap()).collect();
    let schema = batches[0].schema();
    let batch = arrow_select::concat::concat_batches(&schema, &batches).unwrap();
    let i = schema.index_of(column).unwrap();
    let (field, array) = make(batch.column(i));
    let mut fields: Vec<Field> = schema.fields().iter().map(|f| f.as_ref().clone()).collect();
    let mut columns = batch.columns().to_vec();
    fields[i] = field;
    columns[i] = array;
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).unwrap();
    let mut w =
        ArrowWriter::try_new(std::fs::File::create(&path).unwrap(), batch.schema(), None).unwrap();
    w.write(&batch).unwrap();
    w.close().unwrap();
    path
}

/// `observation.state` as a variable-length list, from per-row values.
fn state_list(rows: Vec<Vec<f32>>) -> (Field, ArrayRef) {
    let list = ListArray::from_iter_primitive::<arrow_array::types::Float32Type, _, _>(
        rows.into_iter()
            .map(|r| Some(r.into_iter().map(Some).collect::<Vec<_>>())),
    );
    (
        Field::new("observation.state", list.data_type().clone(), true),
        Arc::new(list),
    )
}

fn states(root: &Path) -> Vec<Vec<f32>> {
    import(root, &ImportOptions::default())
        .unwrap()
        .episodes
        .iter()
        .flat_map(|e| e.steps.iter().map(|s| s.obs.clone()))
        .collect()
}

#[test]
fn ragged_vectors() {
    let (_d, root) = copy_fixture("lerobot-v3-basic");
    let mut rows = states(&root);
    // A variable-length list with every row of 4 values still imports...
    rewrite_data(&root, "observation.state", |_| state_list(rows.clone()));
    assert_eq!(states(&root), rows);
    // ...one row of 3 is an error naming the file, the column and the row.
    rows[9].pop();
    let file = rewrite_data(&root, "observation.state", |_| state_list(rows.clone()));
    let e = import_err(&root, &ImportOptions::default());
    assert!(e.starts_with(&file.display().to_string()), "{e}");
    assert!(
        e.contains("column `observation.state` is ragged: row 9 has 3 values but meta/info.json gives the feature shape [4]"),
        "{e}"
    );
}

#[test]
fn nan_and_infinite_values() {
    for bad in [f32::NAN, f32::INFINITY] {
        let (_d, root) = copy_fixture("lerobot-v3-basic");
        let file = rewrite_data(&root, "action", |a| {
            let l = arrow_array::cast::AsArray::as_fixed_size_list(a.as_ref());
            let mut v: Vec<f32> = l
                .values()
                .as_any()
                .downcast_ref::<Float32Array>()
                .unwrap()
                .values()
                .to_vec();
            v[3 * 12 + 1] = bad; // row 12, second action value
            let Some(DataType::FixedSizeList(item, 3)) = Some(a.data_type().clone()) else {
                panic!("fixture's action is a fixed-size list of 3");
            };
            let arr = arrow_array::FixedSizeListArray::try_new(
                item,
                3,
                Arc::new(Float32Array::from(v)),
                None,
            )
            .unwrap();
            (
                Field::new("action", arr.data_type().clone(), true),
                Arc::new(arr),
            )
        });
        let e = import_err(&root, &ImportOptions::default());
        assert!(e.starts_with(&file.display().to_string()), "{e}");
        // Row 12: episodes 0 (5 frames) and 1 (7 frames) before it, so episode 2, frame 0.
        assert!(
            e.contains(&format!(
                "column `action` is {bad} at row 12 (episode 2, frame 0)"
            )),
            "{e}"
        );
        assert!(e.contains("must be finite"), "{e}");
    }
}

#[test]
fn truncated_parquet_files() {
    for file in [
        "data/chunk-000/file-000.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "meta/tasks.parquet",
    ] {
        let (_d, root) = copy_fixture("lerobot-v3-basic");
        let path = root.join(file);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let e = import_err(&root, &ImportOptions::default());
        assert!(e.starts_with(&path.display().to_string()), "{file}: {e}");
        assert!(e.contains("truncated or damaged"), "{file}: {e}");
    }
    let (_d, root) = copy_fixture("lerobot-v3-basic");
    let path = root.join("data/chunk-000/file-000.parquet");
    std::fs::remove_file(&path).unwrap();
    let e = import_err(&root, &ImportOptions::default());
    assert!(e.starts_with(&path.display().to_string()), "{e}");
    assert!(e.contains("cannot open"), "{e}");
}

#[test]
fn metadata_that_disagrees_with_the_data() {
    let (_d, root) = copy_fixture("lerobot-v3-basic");
    let info = root.join("meta/info.json");
    let text = std::fs::read_to_string(&info).unwrap();
    std::fs::write(
        &info,
        text.replace("\"total_frames\": 22", "\"total_frames\": 23"),
    )
    .unwrap();
    let e = import_err(&root, &ImportOptions::default());
    assert!(
        e.contains("`total_frames` is 23 but the data files hold 22 frames"),
        "{e}"
    );
    std::fs::write(&info, &text).unwrap();
    // Frame 1 of episode 1 (row 6) renumbered 40: frames 0, 2, 3, ... and a gap at 1.
    rewrite_data(&root, "frame_index", |a| {
        let mut v: Vec<i64> = a
            .as_any()
            .downcast_ref::<arrow_array::Int64Array>()
            .unwrap()
            .values()
            .to_vec();
        v[6] = 40;
        (
            Field::new("frame_index", DataType::Int64, true),
            Arc::new(arrow_array::Int64Array::from(v)),
        )
    });
    let e = import_err(&root, &ImportOptions::default());
    assert!(
        e.contains("episode 1: frame_index 2 where 1 was expected"),
        "{e}"
    );
}

#[test]
fn stage_columns_are_checked() {
    let steps = vec![
        EpisodeStep {
            obs: vec![0.0, 1.0],
            action: vec![0.5],
            privileged: vec![],
        };
        4
    ];
    let ep = Episode {
        schema_version: foresight_common::EPISODE_SCHEMA_VERSION,
        id: "robot-1".into(),
        task: "wipe".into(),
        instruction: "wipe the table".into(),
        seed: 0,
        source: EpisodeSource::Expert,
        control_hz: 30.0,
        num_stages: 2,
        steps,
        stage_events: vec![
            StageEvent {
                step: 0,
                stage: 0,
                kind: StageEventKind::Entered,
            },
            StageEvent {
                step: 2,
                stage: 0,
                kind: StageEventKind::Completed,
            },
        ],
        decisions: vec![],
        labels: None,
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x");
    export(std::slice::from_ref(&ep), &out, &ExportOptions::default()).unwrap();
    let back = import(&out, &ImportOptions::default()).unwrap();
    assert_eq!(back.episodes, vec![ep.clone()]);
    assert_eq!(back.stage_source.as_deref(), Some("stage.points"));
    // A stage index out of range.
    rewrite_data(&out, "stage.index", |_| {
        (
            Field::new("stage.index", DataType::Int64, true),
            Arc::new(arrow_array::Int64Array::from(vec![0, 0, 5, 1])),
        )
    });
    let e = import_err(&out, &ImportOptions::default());
    assert!(
        e.contains("column `stage.index` is 5 at row 2 (episode 0, frame 2), outside the 2 stages"),
        "{e}"
    );
}

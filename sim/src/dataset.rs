//! Dataset generation: per task, expert and autonomous episodes written as MCAP files, in
//! parallel, with the composition (the paper's figure 4 as a table).

use crate::{SUITE_VERSION, TASKS, autonomous_episode, expert_episode};
use foresight_common::mcap_episode::{read_episode, write_episode};
use foresight_common::{Episode, EpisodeSource, Outcome};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Seeds of autonomous episodes start here, so their scenes differ from the experts'.
pub const AUTONOMOUS_SEED_BASE: u64 = 1_000_000;

/// How far the seeds of one draw of the data sit from the previous draw's
/// ([`DatasetConfig::draw`]): draw `d` shifts every seed range by `d` strides.
pub const DRAW_SEED_STRIDE: u64 = 100_000;

/// Draws 0..MAX_DRAWS keep each seed range clear of the next one (the experts' stay under
/// [`AUTONOMOUS_SEED_BASE`]).
pub const MAX_DRAWS: u64 = AUTONOMOUS_SEED_BASE / DRAW_SEED_STRIDE;

/// An error naming the allowed range when `draw` is past [`MAX_DRAWS`].
pub fn check_draw(draw: u64) -> anyhow::Result<()> {
    anyhow::ensure!(
        draw < MAX_DRAWS,
        "draw {draw} is out of range: draws 0..{MAX_DRAWS} keep their seeds apart"
    );
    Ok(())
}

/// How far draw `draw` shifts every seed range ([`check_draw`] it first).
pub const fn draw_offset(draw: u64) -> u64 {
    draw * DRAW_SEED_STRIDE
}

#[derive(Clone, Debug)]
pub struct DatasetConfig {
    /// Expert episodes per task (seeds `0..expert`). Suite v6 calibration: 50 by default (v1-v5:
    /// 200), as many as the base learns from (docs/results.md, "Suite v6").
    pub expert: usize,
    /// Autonomous episodes per task (seeds `AUTONOMOUS_SEED_BASE + 0..autonomous`).
    pub autonomous: usize,
    /// Which draw of the data: every seed above is shifted by `draw_offset(draw)`, so draw 0 is
    /// the default dataset and draws 1, 2, .. are other scenes from the same suite.
    pub draw: u64,
    pub tasks: Vec<String>,
    /// Worker threads (0 = available parallelism).
    pub threads: usize,
    /// Keep files that already exist and read back as complete episodes.
    pub resume: bool,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            expert: 50,
            autonomous: 100,
            draw: 0,
            tasks: TASKS.iter().map(|s| s.to_string()).collect(),
            threads: 0,
            resume: true,
        }
    }
}

/// Counts and frames of one outcome class.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Tally {
    pub episodes: usize,
    pub frames: usize,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TaskComposition {
    pub task: String,
    pub expert: Tally,
    pub expert_success: usize,
    pub auto_success: Tally,
    pub auto_partial: Tally,
    pub auto_failure: Tally,
    /// Mean normalized stage score of the autonomous episodes.
    pub auto_stage_score: f32,
    /// Autonomous episodes per injected mode (`none` for clean rollouts).
    pub modes: Vec<(String, usize)>,
}

impl TaskComposition {
    pub fn new(task: &str) -> Self {
        TaskComposition {
            task: task.to_string(),
            ..Default::default()
        }
    }

    pub fn add(&mut self, ep: &Episode) {
        let n = ep.len();
        // the robot's own experience, scripted or a learned policy's, is what the outcome
        // columns count; a policy's rollouts are listed as the mode `policy`
        let mode = match &ep.source {
            EpisodeSource::Autonomous { failure_mode } => {
                Some(failure_mode.clone().unwrap_or_else(|| "none".into()))
            }
            EpisodeSource::Policy { .. } => Some("policy".to_string()),
            EpisodeSource::Expert => None,
        };
        match mode {
            Some(m) => {
                let t = match ep.outcome() {
                    Outcome::Success => &mut self.auto_success,
                    Outcome::Partial => &mut self.auto_partial,
                    Outcome::Failure => &mut self.auto_failure,
                };
                t.episodes += 1;
                t.frames += n;
                let k = self.auto_total();
                self.auto_stage_score += (ep.stage_score() - self.auto_stage_score) / k as f32;
                match self.modes.iter_mut().find(|(x, _)| *x == m) {
                    Some((_, c)) => *c += 1,
                    None => {
                        self.modes.push((m, 1));
                        self.modes.sort();
                    }
                }
            }
            None => {
                self.expert.episodes += 1;
                self.expert.frames += n;
                if ep.is_success() {
                    self.expert_success += 1;
                }
            }
        }
    }

    pub fn auto_total(&self) -> usize {
        self.auto_success.episodes + self.auto_partial.episodes + self.auto_failure.episodes
    }
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Composition {
    pub tasks: Vec<TaskComposition>,
    /// Files written this run (the rest were kept from an earlier run).
    pub written: usize,
}

impl Composition {
    /// Build from episodes (e.g. read back from a directory).
    pub fn from_episodes<'a>(eps: impl IntoIterator<Item = &'a Episode>) -> Self {
        let mut c = Composition::default();
        for e in eps {
            c.add(e);
        }
        c
    }
    pub fn add(&mut self, ep: &Episode) {
        let i = match self.tasks.iter().position(|t| t.task == ep.task) {
            Some(i) => i,
            None => {
                self.tasks.push(TaskComposition::new(&ep.task));
                self.tasks.len() - 1
            }
        };
        self.tasks[i].add(ep);
    }

    /// The composition table (frames and counts per task and outcome).
    pub fn table(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!(
            "{:<16} {:>7} {:>9} {:>8} | {:>6} {:>6} {:>6} {:>9} {:>9} {:>9} {:>6}\n",
            "task",
            "expert",
            "exp_frm",
            "exp_ok",
            "a_succ",
            "a_part",
            "a_fail",
            "succ_frm",
            "part_frm",
            "fail_frm",
            "a_scr"
        ));
        let mut tot = TaskComposition::new("total");
        for t in &self.tasks {
            s.push_str(&row(t));
            tot.expert.episodes += t.expert.episodes;
            tot.expert.frames += t.expert.frames;
            tot.expert_success += t.expert_success;
            for (a, b) in [
                (&mut tot.auto_success, &t.auto_success),
                (&mut tot.auto_partial, &t.auto_partial),
                (&mut tot.auto_failure, &t.auto_failure),
            ] {
                a.episodes += b.episodes;
                a.frames += b.frames;
            }
        }
        let n: usize = self.tasks.iter().map(|t| t.auto_total()).sum();
        if n > 0 {
            tot.auto_stage_score = self
                .tasks
                .iter()
                .map(|t| t.auto_stage_score * t.auto_total() as f32)
                .sum::<f32>()
                / n as f32;
        }
        if self.tasks.len() > 1 {
            s.push_str(&row(&tot));
        }
        s.push_str("\nautonomous modes:\n");
        for t in &self.tasks {
            let m: Vec<String> = t.modes.iter().map(|(k, v)| format!("{k}={v}")).collect();
            s.push_str(&format!("  {:<16} {}\n", t.task, m.join(" ")));
        }
        s
    }
}

fn row(t: &TaskComposition) -> String {
    format!(
        "{:<16} {:>7} {:>9} {:>8} | {:>6} {:>6} {:>6} {:>9} {:>9} {:>9} {:>6.3}\n",
        t.task,
        t.expert.episodes,
        t.expert.frames,
        t.expert_success,
        t.auto_success.episodes,
        t.auto_partial.episodes,
        t.auto_failure.episodes,
        t.auto_success.frames,
        t.auto_partial.frames,
        t.auto_failure.frames,
        t.auto_stage_score
    )
}

/// File path of an episode inside a dataset directory: `dir/<task>/<id>.mcap`.
pub fn episode_path(dir: &Path, task: &str, id: &str) -> PathBuf {
    dir.join(task).join(format!("{id}.mcap"))
}

#[derive(Clone, Copy)]
enum Job {
    Expert(usize, u64),
    Auto(usize, u64),
}

/// The file in a dataset directory that names the suite version its episodes come from.
pub const SUITE_FILE: &str = "suite.json";

/// The suite version of the dataset in `dir`: `None` when the directory holds no episodes and
/// no suite file yet, 1 for a directory of episodes without one (suite v1 wrote none).
pub fn dataset_suite_version(dir: &Path) -> anyhow::Result<Option<u32>> {
    let file = dir.join(SUITE_FILE);
    if file.exists() {
        let text = std::fs::read_to_string(&file)
            .map_err(|e| anyhow::anyhow!("reading {}: {e}", file.display()))?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{} is not JSON: {e}", file.display()))?;
        let version = v["suite_version"]
            .as_u64()
            .ok_or_else(|| anyhow::anyhow!("{} has no numeric `suite_version`", file.display()))?;
        return Ok(Some(version as u32));
    }
    let has_episodes = TASKS.iter().any(|t| dir.join(t).is_dir());
    Ok(has_episodes.then_some(1))
}

/// Errors unless the dataset in `dir` comes from this build's suite version (or is new).
pub fn check_suite_version(dir: &Path) -> anyhow::Result<()> {
    match dataset_suite_version(dir)? {
        Some(v) if v != SUITE_VERSION => anyhow::bail!(
            "{} holds a suite v{v} dataset, but this build's embedded suite is v{SUITE_VERSION} \
             (other actions, observations and experts); delete the directory or pass another \
             --out/--dataset to generate a v{SUITE_VERSION} one",
            dir.display()
        ),
        _ => Ok(()),
    }
}

/// Makes `dir` a dataset directory of this suite version (refusing one of another version) and
/// writes its suite file.
pub fn prepare_dataset_dir(dir: &Path) -> anyhow::Result<()> {
    check_suite_version(dir)?;
    std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("creating {}: {e}", dir.display()))?;
    std::fs::write(
        dir.join(SUITE_FILE),
        format!("{{\"suite_version\": {SUITE_VERSION}}}\n"),
    )
    .map_err(|e| anyhow::anyhow!("writing {}: {e}", dir.join(SUITE_FILE).display()))
}

/// Generate the dataset into `dir`; `progress(done, total)` is called after each episode.
pub fn generate_dataset(
    dir: &Path,
    cfg: &DatasetConfig,
    progress: impl Fn(usize, usize) + Sync,
) -> anyhow::Result<Composition> {
    for t in &cfg.tasks {
        anyhow::ensure!(
            crate::task_index(t).is_some(),
            "unknown task `{t}` (tasks: {TASKS:?})"
        );
    }
    prepare_dataset_dir(dir)?;
    check_draw(cfg.draw)?;
    let offset = draw_offset(cfg.draw);
    let mut jobs = Vec::new();
    for (ti, _) in cfg.tasks.iter().enumerate() {
        jobs.extend((0..cfg.expert as u64).map(|s| Job::Expert(ti, offset + s)));
        jobs.extend(
            (0..cfg.autonomous as u64).map(|s| Job::Auto(ti, AUTONOMOUS_SEED_BASE + offset + s)),
        );
    }
    let threads = if cfg.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        cfg.threads
    };
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let written = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Episode>>> = Mutex::new(vec![None; jobs.len()]);
    let first_err: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    std::thread::scope(|sc| {
        for _ in 0..threads.max(1) {
            sc.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= jobs.len() || first_err.lock().expect("lock").is_some() {
                        break;
                    }
                    let (task, id_seed, expert) = match jobs[i] {
                        Job::Expert(t, s) => (cfg.tasks[t].as_str(), s, true),
                        Job::Auto(t, s) => (cfg.tasks[t].as_str(), s, false),
                    };
                    let kind = if expert { "expert" } else { "autonomous" };
                    let path = episode_path(dir, task, &format!("{task}-{kind}-{id_seed}"));
                    let kept = if cfg.resume && path.exists() {
                        read_episode(&path).ok()
                    } else {
                        None
                    };
                    let ep = match kept {
                        Some(e) => e,
                        None => {
                            let e = if expert {
                                expert_episode(task, id_seed)
                            } else {
                                autonomous_episode(task, id_seed)
                            };
                            if let Err(err) = write_episode(&path, &e) {
                                *first_err.lock().expect("lock") = Some(err);
                                break;
                            }
                            written.fetch_add(1, Ordering::Relaxed);
                            e
                        }
                    };
                    // keep only what the composition needs
                    let slim = Episode {
                        steps: ep
                            .steps
                            .iter()
                            .map(|_| foresight_common::EpisodeStep {
                                obs: Vec::new(),
                                action: Vec::new(),
                                privileged: Vec::new(),
                            })
                            .collect(),
                        ..ep
                    };
                    results.lock().expect("lock")[i] = Some(slim);
                    let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                    progress(d, jobs.len());
                }
            });
        }
    });
    if let Some(e) = first_err.into_inner().expect("lock") {
        return Err(e);
    }
    let eps: Vec<Episode> = results
        .into_inner()
        .expect("lock")
        .into_iter()
        .flatten()
        .collect();
    let mut c = Composition::from_episodes(&eps);
    c.written = written.into_inner();
    Ok(c)
}

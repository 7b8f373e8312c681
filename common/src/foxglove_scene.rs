//! Foxglove 3D scene messages built from a step's privileged vector (docs/episode-format.md,
//! "3D scene"): a `foxglove.SceneUpdate` with a cube per object and a sphere per gripper, and a
//! `foxglove.FrameTransforms` with world -> base and world -> gripper_left / gripper_right.
//!
//! Only a privileged vector with the embedded simulator's layout ([`SIM_PRIVILEGED_DIM`] floats)
//! gives a scene; any other length (an imported dataset, a remote robot) gives `None`. The
//! layout constants are ours; `sim/tests/mcap_files.rs` asserts they equal `foresight-sim`'s.
//!
//! The JSON Schemas follow Foxglove's documented message definitions
//! (docs.foxglove.dev, "Message schemas": SceneUpdate, SceneEntity, CubePrimitive, ...,
//! FrameTransforms, FrameTransform), written out here with every nested type inlined, as
//! Foxglove's published JSON schemas are; they also list the fields our messages always carry
//! as `required`.

use serde::Serialize;
use serde_json::{Value, json};
use std::sync::LazyLock;

/// Objects in the simulator's privileged vector (`foresight_sim::MAX_OBJS`).
pub const SIM_OBJECTS: usize = 12;
/// Floats per object: position 3, quaternion x y z w 4, linear velocity 3.
pub const SIM_OBJECT_STRIDE: usize = 10;
/// Where the grippers start: per gripper position 3, wrist, grip (0 open .. 1 closed), held
/// object index + 1 (0: none).
pub const SIM_GRIPPERS_AT: usize = SIM_OBJECTS * SIM_OBJECT_STRIDE;
/// Floats per gripper.
pub const SIM_GRIPPER_STRIDE: usize = 6;
/// Where the base x, y, yaw start.
pub const SIM_BASE_AT: usize = SIM_GRIPPERS_AT + 2 * SIM_GRIPPER_STRIDE;
/// Length of the simulator's privileged vector (`foresight_sim::PRIVILEGED_DIM`): the above,
/// then stage points 4 and task scalars 4.
pub const SIM_PRIVILEGED_DIM: usize = SIM_BASE_AT + 3 + 4 + 4;

/// Schema name of the scene channel.
pub const SCENE_SCHEMA_NAME: &str = "foxglove.SceneUpdate";
/// Schema name of the transforms channel.
pub const TF_SCHEMA_NAME: &str = "foxglove.FrameTransforms";
/// The fixed frame every entity and transform refers to.
pub const WORLD_FRAME: &str = "world";
/// Child frames of the transforms.
pub const BASE_FRAME: &str = "base";
pub const GRIPPER_FRAMES: [&str; 2] = ["gripper_left", "gripper_right"];
/// Edge of the cube drawn for each object (m); the privileged vector carries no sizes.
pub const OBJECT_SIZE: f64 = 0.04;
/// Diameter of the sphere drawn for each gripper (m).
pub const GRIPPER_SIZE: f64 = 0.03;

/// Whether `privileged` has the simulator's layout.
pub fn has_sim_layout(privileged: &[f32]) -> bool {
    privileged.len() == SIM_PRIVILEGED_DIM
}

fn num(ty: &str) -> Value {
    json!({ "type": ty })
}

/// An object type whose every property is required.
fn obj(title: &str, props: Value) -> Value {
    let required: Vec<String> = props
        .as_object()
        .expect("properties are an object")
        .keys()
        .cloned()
        .collect();
    json!({ "title": title, "type": "object", "properties": props, "required": required })
}

/// An object type that requires only `required` (the fields our messages always carry).
fn obj_requiring(title: &str, props: Value, required: &[&str]) -> Value {
    let mut o = obj(title, props);
    o["required"] = json!(required);
    o
}

fn array(items: Value) -> Value {
    json!({ "type": "array", "items": items })
}

fn time() -> Value {
    obj(
        "time",
        json!({
            "sec": { "type": "integer", "minimum": 0 },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 },
        }),
    )
}

fn duration() -> Value {
    obj(
        "duration",
        json!({
            "sec": { "type": "integer" },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 },
        }),
    )
}

fn vector3(title: &str) -> Value {
    obj(
        title,
        json!({ "x": num("number"), "y": num("number"), "z": num("number") }),
    )
}

fn quaternion() -> Value {
    obj(
        "foxglove.Quaternion",
        json!({ "x": num("number"), "y": num("number"), "z": num("number"), "w": num("number") }),
    )
}

fn pose() -> Value {
    obj(
        "foxglove.Pose",
        json!({ "position": vector3("foxglove.Vector3"), "orientation": quaternion() }),
    )
}

fn color() -> Value {
    let c = json!({ "type": "number", "minimum": 0, "maximum": 1 });
    obj(
        "foxglove.Color",
        json!({ "r": c.clone(), "g": c.clone(), "b": c.clone(), "a": c }),
    )
}

fn scene_entity() -> Value {
    let point = vector3("foxglove.Point3");
    let indices = array(json!({ "type": "integer", "minimum": 0 }));
    obj_requiring(
        "foxglove.SceneEntity",
        json!({
            "timestamp": time(),
            "frame_id": num("string"),
            "id": num("string"),
            "lifetime": duration(),
            "frame_locked": num("boolean"),
            "metadata": array(obj(
                "foxglove.KeyValuePair",
                json!({ "key": num("string"), "value": num("string") }),
            )),
            "arrows": array(obj("foxglove.ArrowPrimitive", json!({
                "pose": pose(),
                "shaft_length": num("number"),
                "shaft_diameter": num("number"),
                "head_length": num("number"),
                "head_diameter": num("number"),
                "color": color(),
            }))),
            "cubes": array(obj("foxglove.CubePrimitive", json!({
                "pose": pose(),
                "size": vector3("foxglove.Vector3"),
                "color": color(),
            }))),
            "spheres": array(obj("foxglove.SpherePrimitive", json!({
                "pose": pose(),
                "size": vector3("foxglove.Vector3"),
                "color": color(),
            }))),
            "cylinders": array(obj("foxglove.CylinderPrimitive", json!({
                "pose": pose(),
                "size": vector3("foxglove.Vector3"),
                "bottom_scale": num("number"),
                "top_scale": num("number"),
                "color": color(),
            }))),
            "lines": array(obj("foxglove.LinePrimitive", json!({
                "type": { "type": "integer", "enum": [0, 1, 2] },
                "pose": pose(),
                "thickness": num("number"),
                "scale_invariant": num("boolean"),
                "points": array(point.clone()),
                "color": color(),
                "colors": array(color()),
                "indices": indices.clone(),
            }))),
            "triangles": array(obj("foxglove.TriangleListPrimitive", json!({
                "pose": pose(),
                "points": array(point),
                "color": color(),
                "colors": array(color()),
                "indices": indices,
            }))),
            "texts": array(obj("foxglove.TextPrimitive", json!({
                "pose": pose(),
                "billboard": num("boolean"),
                "font_size": num("number"),
                "scale_invariant": num("boolean"),
                "color": color(),
                "text": num("string"),
            }))),
            "models": array(obj("foxglove.ModelPrimitive", json!({
                "pose": pose(),
                "scale": vector3("foxglove.Vector3"),
                "color": color(),
                "override_color": num("boolean"),
                "url": num("string"),
                "media_type": num("string"),
                "data": { "type": "string", "contentEncoding": "base64" },
            }))),
        }),
        // the primitive arrays (and metadata) an entity does not use are left out
        &["timestamp", "frame_id", "id", "lifetime", "frame_locked"],
    )
}

/// JSON Schema of `foxglove.SceneUpdate`.
pub static SCENE_UPDATE_SCHEMA: LazyLock<String> = LazyLock::new(|| {
    let mut s = obj_requiring(
        SCENE_SCHEMA_NAME,
        json!({
            "deletions": array(obj("foxglove.SceneEntityDeletion", json!({
                "timestamp": time(),
                "type": { "type": "integer", "enum": [0, 1], "description": "0 MATCHING_ID, 1 ALL" },
                "id": num("string"),
            }))),
            "entities": array(scene_entity()),
        }),
        &["entities"], // no deletions: every entity is re-sent each step
    );
    s["description"] = json!("An update to the entities displayed in a 3D scene");
    s.to_string()
});

/// JSON Schema of `foxglove.FrameTransforms`.
pub static FRAME_TRANSFORMS_SCHEMA: LazyLock<String> = LazyLock::new(|| {
    let mut s = obj(
        TF_SCHEMA_NAME,
        json!({
            "transforms": array(obj("foxglove.FrameTransform", json!({
                "timestamp": time(),
                "parent_frame_id": num("string"),
                "child_frame_id": num("string"),
                "translation": vector3("foxglove.Vector3"),
                "rotation": quaternion(),
            }))),
        }),
    );
    s["description"] = json!("An array of FrameTransform messages");
    s.to_string()
});

/// Positions (m) and quaternion components are written to 1e-5 (0.01 mm; about 2e-5 rad),
/// colours to 1e-3: the viewer needs no more, and shorter numbers compress better (writing
/// shapes to 1e-4 instead saved under 1 % of a file more).
const POS_SCALE: f64 = 1e5;
const COLOR_SCALE: f64 = 1e3;

/// `x` rounded to `1 / scale`; a non-finite value is written as 0 (JSON has no NaN).
fn round(x: f64, scale: f64) -> f64 {
    if x.is_finite() {
        (x * scale).round() / scale + 0.0 // + 0.0: no "-0.0"
    } else {
        0.0
    }
}

#[derive(Serialize)]
struct Time {
    sec: u64,
    nsec: u64,
}

impl Time {
    fn ns(t_ns: u64) -> Time {
        Time {
            sec: t_ns / 1_000_000_000,
            nsec: t_ns % 1_000_000_000,
        }
    }
}

#[derive(Serialize)]
struct Xyz {
    x: f64,
    y: f64,
    z: f64,
}

impl Xyz {
    fn pos(p: &[f32]) -> Xyz {
        Xyz {
            x: round(p[0] as f64, POS_SCALE),
            y: round(p[1] as f64, POS_SCALE),
            z: round(p[2] as f64, POS_SCALE),
        }
    }
    fn cube(edge: f64) -> Xyz {
        Xyz {
            x: edge,
            y: edge,
            z: edge,
        }
    }
}

#[derive(Serialize)]
struct Quat {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

impl Quat {
    fn new(q: [f64; 4]) -> Quat {
        let [x, y, z, w] = q.map(|v| round(v, POS_SCALE));
        Quat { x, y, z, w }
    }
}

#[derive(Serialize)]
struct Rgba {
    r: f64,
    g: f64,
    b: f64,
    a: f64,
}

impl Rgba {
    fn new(r: f64, g: f64, b: f64, a: f64) -> Rgba {
        let [r, g, b, a] = [r, g, b, a].map(|v| round(v, COLOR_SCALE));
        Rgba { r, g, b, a }
    }
}

#[derive(Serialize)]
struct Pose {
    position: Xyz,
    orientation: Quat,
}

/// A `foxglove.CubePrimitive` or `foxglove.SpherePrimitive`.
#[derive(Serialize)]
struct Shape {
    pose: Pose,
    size: Xyz,
    color: Rgba,
}

#[derive(Serialize)]
struct KeyValue<'a> {
    key: &'static str,
    value: &'a str,
}

/// A `foxglove.SceneEntity`; the primitive arrays it does not use are left out (the schema does
/// not require them and Foxglove reads a missing array as empty).
#[derive(Serialize)]
struct Entity<'a> {
    timestamp: Time,
    frame_id: &'static str,
    id: &'a str,
    lifetime: Time,
    frame_locked: bool,
    #[serde(skip_serializing_if = "<[_]>::is_empty")]
    metadata: &'a [KeyValue<'a>],
    #[serde(skip_serializing_if = "<[_]>::is_empty")]
    cubes: &'a [Shape],
    #[serde(skip_serializing_if = "<[_]>::is_empty")]
    spheres: &'a [Shape],
}

#[derive(Serialize)]
struct SceneUpdate<'a> {
    entities: &'a [Entity<'a>],
}

#[derive(Serialize)]
struct FrameTransform {
    timestamp: Time,
    parent_frame_id: &'static str,
    child_frame_id: &'static str,
    translation: Xyz,
    rotation: Quat,
}

#[derive(Serialize)]
struct FrameTransforms<'a> {
    transforms: &'a [FrameTransform],
}

/// Rotation about z by `yaw`, then about the (rotated) x axis by `roll`: Rz(yaw) * Rx(roll).
fn yaw_roll(yaw: f32, roll: f32) -> [f64; 4] {
    let (sz, cz) = ((yaw as f64) / 2.0).sin_cos();
    let (sx, cx) = ((roll as f64) / 2.0).sin_cos();
    [cz * sx, sz * sx, cx * sz, cz * cx]
}

/// Distinct colours for the object slots.
const PALETTE: [[f64; 3]; 6] = [
    [0.89, 0.10, 0.11],
    [1.00, 0.50, 0.00],
    [0.60, 0.31, 0.64],
    [0.22, 0.49, 0.72],
    [0.30, 0.69, 0.29],
    [0.65, 0.34, 0.16],
];

/// Entity ids of the object slots (and `held` values).
const SLOT_IDS: [&str; SIM_OBJECTS] =
    ["0", "1", "2", "3", "4", "5", "6", "7", "8", "9", "10", "11"];

fn gripper(privileged: &[f32], k: usize) -> &[f32] {
    &privileged[SIM_GRIPPERS_AT + k * SIM_GRIPPER_STRIDE..][..SIM_GRIPPER_STRIDE]
}

/// Appends the JSON `foxglove.SceneUpdate` of one step at log time `t_ns` to `out`: entity
/// `"<slot>"` (a cube at the object's pose) per object slot in use (unused slots are zero, so
/// their quaternion is), and entities `gripper_left` / `gripper_right` (a sphere, green open ..
/// red closed). Writes nothing and returns false unless `privileged` has the simulator's layout.
pub fn write_scene_update(
    out: &mut Vec<u8>,
    privileged: &[f32],
    t_ns: u64,
) -> serde_json::Result<bool> {
    if !has_sim_layout(privileged) {
        return Ok(false);
    }
    let mut cubes = Vec::with_capacity(SIM_OBJECTS);
    for i in 0..SIM_OBJECTS {
        let o = &privileged[i * SIM_OBJECT_STRIDE..(i + 1) * SIM_OBJECT_STRIDE];
        let q = &o[3..7];
        let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        if norm.is_nan() || norm <= 0.5 {
            continue; // an unused slot
        }
        let [r, g, b] = PALETTE[i % PALETTE.len()];
        let q = [q[0], q[1], q[2], q[3]].map(|v| (v / norm) as f64);
        cubes.push((
            i,
            Shape {
                pose: Pose {
                    position: Xyz::pos(&o[0..3]),
                    orientation: Quat::new(q),
                },
                size: Xyz::cube(OBJECT_SIZE),
                color: Rgba::new(r, g, b, 1.0),
            },
        ));
    }
    let yaw = privileged[SIM_BASE_AT + 2];
    let grippers = [0, 1].map(|k| {
        let g = gripper(privileged, k);
        let grip = if g[4].is_finite() {
            (g[4] as f64).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let held = g[5].round() as i64 - 1;
        let sphere = Shape {
            pose: Pose {
                position: Xyz::pos(&g[0..3]),
                orientation: Quat::new(yaw_roll(yaw, g[3])),
            },
            size: Xyz::cube(GRIPPER_SIZE),
            color: Rgba::new(grip, 1.0 - grip, 0.1, 0.9),
        };
        let held = match usize::try_from(held) {
            Ok(h) if h < SIM_OBJECTS => SLOT_IDS[h].to_string(),
            Ok(h) => h.to_string(),
            Err(_) => "none".to_string(),
        };
        (sphere, format!("{grip:.2}"), held)
    });
    let metadata = grippers.each_ref().map(|(_, grip, held)| {
        [
            KeyValue {
                key: "grip",
                value: grip,
            },
            KeyValue {
                key: "held",
                value: held,
            },
        ]
    });
    let entity = |id, metadata, cubes, spheres| Entity {
        timestamp: Time::ns(t_ns),
        frame_id: WORLD_FRAME,
        id,
        lifetime: Time { sec: 0, nsec: 0 },
        frame_locked: false,
        metadata,
        cubes,
        spheres,
    };
    let mut entities = Vec::with_capacity(cubes.len() + 2);
    for (i, cube) in &cubes {
        entities.push(entity(SLOT_IDS[*i], &[], std::slice::from_ref(cube), &[]));
    }
    for (k, name) in GRIPPER_FRAMES.iter().enumerate() {
        entities.push(entity(
            name,
            &metadata[k],
            &[],
            std::slice::from_ref(&grippers[k].0),
        ));
    }
    serde_json::to_writer(
        out,
        &SceneUpdate {
            entities: &entities,
        },
    )?;
    Ok(true)
}

/// Appends the JSON `foxglove.FrameTransforms` of one step at log time `t_ns` to `out`: world ->
/// base (base x, y at z 0, yaw) and world -> gripper_left / gripper_right (TCP position; base
/// yaw, then wrist roll). Writes nothing and returns false unless `privileged` has the
/// simulator's layout.
pub fn write_frame_transforms(
    out: &mut Vec<u8>,
    privileged: &[f32],
    t_ns: u64,
) -> serde_json::Result<bool> {
    if !has_sim_layout(privileged) {
        return Ok(false);
    }
    let b = &privileged[SIM_BASE_AT..SIM_BASE_AT + 3];
    let tf = |child, translation, rotation| FrameTransform {
        timestamp: Time::ns(t_ns),
        parent_frame_id: WORLD_FRAME,
        child_frame_id: child,
        translation,
        rotation: Quat::new(rotation),
    };
    let [l, r] = [0, 1].map(|k| {
        let g = gripper(privileged, k);
        tf(GRIPPER_FRAMES[k], Xyz::pos(&g[0..3]), yaw_roll(b[2], g[3]))
    });
    let transforms = [
        tf(
            BASE_FRAME,
            Xyz::pos(&[b[0], b[1], 0.0]),
            yaw_roll(b[2], 0.0),
        ),
        l,
        r,
    ];
    serde_json::to_writer(
        out,
        &FrameTransforms {
            transforms: &transforms,
        },
    )?;
    Ok(true)
}

fn to_value(
    write: fn(&mut Vec<u8>, &[f32], u64) -> serde_json::Result<bool>,
    privileged: &[f32],
    t_ns: u64,
) -> Option<Value> {
    let mut buf = Vec::new();
    write(&mut buf, privileged, t_ns)
        .expect("serializes")
        .then(|| serde_json::from_slice(&buf).expect("our JSON parses"))
}

/// [`write_scene_update`]'s message as a JSON value (for inspection and tests).
pub fn scene_update(privileged: &[f32], t_ns: u64) -> Option<Value> {
    to_value(write_scene_update, privileged, t_ns)
}

/// [`write_frame_transforms`]'s message as a JSON value (for inspection and tests).
pub fn frame_transforms(privileged: &[f32], t_ns: u64) -> Option<Value> {
    to_value(write_frame_transforms, privileged, t_ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mcap_scene_only_for_the_sim_layout() {
        assert_eq!(SIM_PRIVILEGED_DIM, 143);
        assert!(scene_update(&[0.0; 10], 0).is_none());
        assert!(frame_transforms(&[], 0).is_none());
        let mut p = vec![0.0f32; SIM_PRIVILEGED_DIM];
        // object 2 at (0.1, 0.2, 0.3), identity; gripper right closed holding object 2
        p[20..27].copy_from_slice(&[0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0]);
        p[SIM_GRIPPERS_AT + 6..SIM_GRIPPERS_AT + 12]
            .copy_from_slice(&[0.1, 0.2, 0.35, 0.5, 1.0, 3.0]);
        p[SIM_BASE_AT..SIM_BASE_AT + 3].copy_from_slice(&[-0.4, 0.0, std::f32::consts::PI]);
        let s = scene_update(&p, 1_500_000_000).unwrap();
        let ents = s["entities"].as_array().unwrap();
        let ids: Vec<&str> = ents.iter().map(|e| e["id"].as_str().unwrap()).collect();
        assert_eq!(ids, ["2", "gripper_left", "gripper_right"]);
        assert_eq!(ents[0]["timestamp"], json!({"sec": 1, "nsec": 500_000_000}));
        assert_eq!(ents[0]["cubes"][0]["pose"]["position"]["y"], json!(0.2));
        assert_eq!(ents[2]["spheres"][0]["color"]["r"], json!(1.0));
        assert_eq!(ents[2]["metadata"][1]["value"], json!("2"));
        let t = frame_transforms(&p, 0).unwrap();
        let tr = t["transforms"].as_array().unwrap();
        assert_eq!(tr.len(), 3);
        assert_eq!(tr[0]["child_frame_id"], json!("base"));
        // yaw pi: rotation (0, 0, 1, ~0)
        assert!((tr[0]["rotation"]["z"].as_f64().unwrap() - 1.0).abs() < 1e-9);
        // the schemas are JSON
        for s in [&*SCENE_UPDATE_SCHEMA, &*FRAME_TRANSFORMS_SCHEMA] {
            let v: Value = serde_json::from_str(s).unwrap();
            assert_eq!(v["type"], json!("object"));
        }
    }
}

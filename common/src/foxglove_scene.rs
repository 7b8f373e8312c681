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

fn obj(title: &str, props: Value) -> Value {
    let required: Vec<String> = props
        .as_object()
        .expect("properties are an object")
        .keys()
        .cloned()
        .collect();
    json!({ "title": title, "type": "object", "properties": props, "required": required })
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
    obj(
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
    )
}

/// JSON Schema of `foxglove.SceneUpdate`.
pub static SCENE_UPDATE_SCHEMA: LazyLock<String> = LazyLock::new(|| {
    let mut s = obj(
        SCENE_SCHEMA_NAME,
        json!({
            "deletions": array(obj("foxglove.SceneEntityDeletion", json!({
                "timestamp": time(),
                "type": { "type": "integer", "enum": [0, 1], "description": "0 MATCHING_ID, 1 ALL" },
                "id": num("string"),
            }))),
            "entities": array(scene_entity()),
        }),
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

/// An f32 as the shortest decimal that reads back to it, so messages stay short.
fn f(x: f32) -> f64 {
    if x.is_finite() {
        x.to_string().parse().unwrap_or(x as f64)
    } else {
        0.0
    }
}

fn stamp(t_ns: u64) -> Value {
    json!({ "sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000 })
}

fn xyz(p: &[f32]) -> Value {
    json!({ "x": f(p[0]), "y": f(p[1]), "z": f(p[2]) })
}

fn quat(q: [f64; 4]) -> Value {
    json!({ "x": q[0], "y": q[1], "z": q[2], "w": q[3] })
}

/// Rotation about z by `yaw`, then about the (rotated) x axis by `roll`: Rz(yaw) * Rx(roll).
fn yaw_roll(yaw: f32, roll: f32) -> [f64; 4] {
    let (sz, cz) = ((yaw as f64) / 2.0).sin_cos();
    let (sx, cx) = ((roll as f64) / 2.0).sin_cos();
    [cz * sx, sz * sx, cx * sz, cz * cx]
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({ "r": r, "g": g, "b": b, "a": a })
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

fn entity(t_ns: u64, id: String, metadata: Value, cubes: Value, spheres: Value) -> Value {
    json!({
        "timestamp": stamp(t_ns),
        "frame_id": WORLD_FRAME,
        "id": id,
        "lifetime": { "sec": 0, "nsec": 0 },
        "frame_locked": false,
        "metadata": metadata,
        "arrows": [],
        "cubes": cubes,
        "spheres": spheres,
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    })
}

/// The `foxglove.SceneUpdate` of one step at log time `t_ns`: entity `"<slot>"` (a cube at the
/// object's pose) per object slot in use (unused slots are zero, so their quaternion is), and
/// entities `gripper_left` / `gripper_right` (a sphere, green open .. red closed). `None` unless
/// `privileged` has the simulator's layout.
pub fn scene_update(privileged: &[f32], t_ns: u64) -> Option<Value> {
    if !has_sim_layout(privileged) {
        return None;
    }
    let mut entities = Vec::new();
    for i in 0..SIM_OBJECTS {
        let o = &privileged[i * SIM_OBJECT_STRIDE..(i + 1) * SIM_OBJECT_STRIDE];
        let q = &o[3..7];
        let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        if norm.is_nan() || norm <= 0.5 {
            continue; // an unused slot
        }
        let [r, g, b] = PALETTE[i % PALETTE.len()];
        let orientation = json!({
            "x": f(q[0] / norm), "y": f(q[1] / norm), "z": f(q[2] / norm), "w": f(q[3] / norm),
        });
        let cube = json!({
            "pose": { "position": xyz(&o[0..3]), "orientation": orientation },
            "size": { "x": OBJECT_SIZE, "y": OBJECT_SIZE, "z": OBJECT_SIZE },
            "color": rgba(r, g, b, 1.0),
        });
        entities.push(entity(
            t_ns,
            i.to_string(),
            json!([]),
            json!([cube]),
            json!([]),
        ));
    }
    let yaw = privileged[SIM_BASE_AT + 2];
    for (k, name) in GRIPPER_FRAMES.iter().enumerate() {
        let g = &privileged[SIM_GRIPPERS_AT + k * SIM_GRIPPER_STRIDE..][..SIM_GRIPPER_STRIDE];
        let grip = f(g[4]).clamp(0.0, 1.0);
        let held = g[5].round() as i64 - 1;
        let sphere = json!({
            "pose": { "position": xyz(&g[0..3]), "orientation": quat(yaw_roll(yaw, g[3])) },
            "size": { "x": GRIPPER_SIZE, "y": GRIPPER_SIZE, "z": GRIPPER_SIZE },
            "color": rgba(grip, 1.0 - grip, 0.1, 0.9),
        });
        let metadata = json!([
            { "key": "grip", "value": format!("{grip:.2}") },
            { "key": "held", "value": if held >= 0 { held.to_string() } else { "none".into() } },
        ]);
        entities.push(entity(
            t_ns,
            (*name).to_string(),
            metadata,
            json!([]),
            json!([sphere]),
        ));
    }
    Some(json!({ "deletions": [], "entities": entities }))
}

/// The `foxglove.FrameTransforms` of one step at log time `t_ns`: world -> base (base x, y at
/// z 0, yaw) and world -> gripper_left / gripper_right (TCP position; base yaw, then wrist roll).
/// `None` unless `privileged` has the simulator's layout.
pub fn frame_transforms(privileged: &[f32], t_ns: u64) -> Option<Value> {
    if !has_sim_layout(privileged) {
        return None;
    }
    let b = &privileged[SIM_BASE_AT..SIM_BASE_AT + 3];
    let tf = |child: &str, translation: Value, rotation: [f64; 4]| {
        json!({
            "timestamp": stamp(t_ns),
            "parent_frame_id": WORLD_FRAME,
            "child_frame_id": child,
            "translation": translation,
            "rotation": quat(rotation),
        })
    };
    let mut transforms = vec![tf(
        BASE_FRAME,
        json!({ "x": f(b[0]), "y": f(b[1]), "z": 0.0 }),
        yaw_roll(b[2], 0.0),
    )];
    for (k, name) in GRIPPER_FRAMES.iter().enumerate() {
        let g = &privileged[SIM_GRIPPERS_AT + k * SIM_GRIPPER_STRIDE..][..SIM_GRIPPER_STRIDE];
        transforms.push(tf(name, xyz(&g[0..3]), yaw_roll(b[2], g[3])));
    }
    Some(json!({ "transforms": transforms }))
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

//! The Foxglove message types a play recording uses, as JSON: Foxglove decodes a
//! JSON-encoded MCAP channel by its schema's name (`foxglove.FrameTransforms`,
//! `foxglove.SceneUpdate`), so these builders follow the field names and types of
//! Foxglove's published message schemas (times as `{sec, nsec}`, vectors as `{x, y, z}`,
//! quaternions as `{x, y, z, w}`, colours as `{r, g, b, a}` in 0..1).
use rwm_actors::sim::{LinkPose, LinkShape};
use serde_json::{json, Value};

/// Schema name of one message holding every link's transform for one step.
pub(crate) const FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";
/// Schema name of a set of 3D primitives.
pub(crate) const SCENE_UPDATE: &str = "foxglove.SceneUpdate";

/// The root frame every link's transform hangs from.
pub(crate) const WORLD_FRAME: &str = "world";

/// A colour, each channel in 0..1.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rgba(pub(crate) f32, pub(crate) f32, pub(crate) f32, pub(crate) f32);

/// The robot's links (a light steel grey, slightly translucent so overlapping shapes show).
pub(crate) const LINK_COLOR: Rgba = Rgba(0.72, 0.75, 0.80, 0.9);
/// The commanded base velocity.
pub(crate) const COMMAND_COLOR: Rgba = Rgba(0.15, 0.45, 0.95, 1.0);
/// The measured base velocity.
pub(crate) const MEASURED_COLOR: Rgba = Rgba(0.95, 0.35, 0.10, 1.0);

/// `{sec, nsec}` of a time in ns.
pub(crate) fn time(ns: u64) -> Value {
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

fn vector3(v: [f32; 3]) -> Value {
    json!({ "x": v[0], "y": v[1], "z": v[2] })
}

fn quaternion(q: [f32; 4]) -> Value {
    json!({ "x": q[0], "y": q[1], "z": q[2], "w": q[3] })
}

fn color(c: Rgba) -> Value {
    json!({ "r": c.0, "g": c.1, "b": c.2, "a": c.3 })
}

fn pose(p: &LinkPose) -> Value {
    json!({ "position": vector3(p.position), "orientation": quaternion(p.rotation) })
}

/// A `foxglove.FrameTransforms`: link `names[i]` at world pose `poses[i]`, at `ns`.
pub(crate) fn frame_transforms(ns: u64, names: &[String], poses: &[LinkPose]) -> Value {
    let transforms: Vec<Value> = names
        .iter()
        .zip(poses)
        .map(|(name, p)| {
            json!({
                "timestamp": time(ns),
                "parent_frame_id": WORLD_FRAME,
                "child_frame_id": name,
                "translation": vector3(p.position),
                "rotation": quaternion(p.rotation),
            })
        })
        .collect();
    json!({ "transforms": transforms })
}

/// A scene entity with no primitive yet, placed in `frame` (moving with it), replaced by
/// the next entity of the same id and otherwise kept for ever (lifetime 0).
fn entity(ns: u64, frame: &str, id: &str) -> serde_json::Map<String, Value> {
    let mut e = serde_json::Map::new();
    e.insert("timestamp".into(), time(ns));
    e.insert("frame_id".into(), frame.into());
    e.insert("id".into(), id.into());
    e.insert("lifetime".into(), time(0));
    e.insert("frame_locked".into(), true.into());
    for list in ["metadata", "arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"] {
        e.insert(list.into(), Value::Array(Vec::new()));
    }
    e
}

fn push(e: &mut serde_json::Map<String, Value>, list: &str, primitive: Value) {
    if let Some(Value::Array(items)) = e.get_mut(list) {
        items.push(primitive);
    }
}

/// A `foxglove.SceneUpdate` drawing every link's collision shapes in the link's own frame.
pub(crate) fn robot_scene(ns: u64, names: &[String], shapes: &[Vec<LinkShape>]) -> Value {
    let c = color(LINK_COLOR);
    let entities: Vec<Value> = names
        .iter()
        .zip(shapes)
        .filter(|(_, s)| !s.is_empty())
        .map(|(name, link_shapes)| {
            let mut e = entity(ns, name, &format!("link/{name}"));
            for shape in link_shapes {
                match shape {
                    LinkShape::Box { pose: p, size } => {
                        push(&mut e, "cubes", json!({ "pose": pose(p), "size": vector3(*size), "color": c }))
                    }
                    LinkShape::Sphere { pose: p, radius } => {
                        let d = 2.0 * radius;
                        push(&mut e, "spheres", json!({ "pose": pose(p), "size": vector3([d, d, d]), "color": c }))
                    }
                    LinkShape::Cylinder { pose: p, radius, length } => {
                        let d = 2.0 * radius;
                        let cylinder = json!({
                            "pose": pose(p),
                            "size": vector3([d, d, *length]),
                            "bottom_scale": 1.0,
                            "top_scale": 1.0,
                            "color": c,
                        });
                        push(&mut e, "cylinders", cylinder)
                    }
                }
            }
            Value::Object(e)
        })
        .collect();
    json!({ "deletions": [], "entities": entities })
}

/// An arrow from `from` along the world-frame vector `v` (none for a vector shorter
/// than 1 mm, which has no direction to draw).
fn arrow(from: [f32; 3], v: [f32; 3], c: Rgba) -> Option<Value> {
    let length = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if !length.is_finite() || length < 1e-3 {
        return None;
    }
    // An arrow points along its pose's x axis: the rotation taking x onto v.
    let d = [v[0] / length, v[1] / length, v[2] / length];
    let (axis, cos) = ([0.0, -d[2], d[1]], d[0]);
    let q = if cos < -0.999_999 {
        [0.0, 0.0, 1.0, 0.0]
    } else {
        let w = 1.0 + cos;
        let n = (axis[1] * axis[1] + axis[2] * axis[2] + w * w).sqrt();
        [0.0, axis[1] / n, axis[2] / n, w / n]
    };
    let head = (0.3 * length).min(0.12);
    Some(json!({
        "pose": pose(&LinkPose { position: from, rotation: q }),
        "shaft_length": length - head,
        "shaft_diameter": 0.02,
        "head_length": head,
        "head_diameter": 0.05,
        "color": color(c),
    }))
}

/// A `foxglove.SceneUpdate` with the commanded and the measured base velocity as arrows
/// from a point above the base (world frame).
pub(crate) fn velocity_arrows(ns: u64, from: [f32; 3], commanded: [f32; 3], measured: [f32; 3]) -> Value {
    let mut e = entity(ns, WORLD_FRAME, "base_velocity");
    e.insert("frame_locked".into(), false.into());
    for (v, c) in [(commanded, COMMAND_COLOR), (measured, MEASURED_COLOR)] {
        if let Some(a) = arrow(from, v, c) {
            push(&mut e, "arrows", a);
        }
    }
    json!({ "deletions": [], "entities": [Value::Object(e)] })
}

/// A JSON Schema for a channel: Foxglove reads the message by the schema's name; the
/// schema says which fields a message has, for tools that check it.
pub(crate) fn json_schema(name: &str) -> String {
    let time =
        json!({ "type": "object", "properties": { "sec": { "type": "integer" }, "nsec": { "type": "integer" } } });
    let xyz = json!({ "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" } } });
    let schema = match name {
        FRAME_TRANSFORMS => json!({
            "title": FRAME_TRANSFORMS,
            "type": "object",
            "properties": { "transforms": { "type": "array", "items": { "type": "object", "properties": {
                "timestamp": time,
                "parent_frame_id": { "type": "string" },
                "child_frame_id": { "type": "string" },
                "translation": xyz,
                "rotation": { "type": "object" },
            } } } },
        }),
        SCENE_UPDATE => json!({
            "title": SCENE_UPDATE,
            "type": "object",
            "properties": {
                "deletions": { "type": "array" },
                "entities": { "type": "array", "items": { "type": "object", "properties": {
                    "timestamp": time,
                    "frame_id": { "type": "string" },
                    "id": { "type": "string" },
                    "lifetime": time,
                    "frame_locked": { "type": "boolean" },
                    "arrows": { "type": "array" },
                    "cubes": { "type": "array" },
                    "spheres": { "type": "array" },
                    "cylinders": { "type": "array" },
                } } },
            },
        }),
        other => json!({ "title": other, "type": "object" }),
    };
    schema.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rotate(q: [f32; 4], v: [f32; 3]) -> [f32; 3] {
        // v' = v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z).
        let u = [q[0], q[1], q[2]];
        let cross = |a: [f32; 3], b: [f32; 3]| {
            [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
        };
        let t = cross(u, v);
        let t2 = cross(u, t);
        [0, 1, 2].map(|i| v[i] + 2.0 * q[3] * t[i] + 2.0 * t2[i])
    }

    #[test]
    fn an_arrow_points_along_its_vector_and_is_as_long() {
        for v in [[1.0, 0.0, 0.0], [0.0, 0.5, 0.0], [-0.3, 0.4, 0.0], [-1.0, 0.0, 0.0], [0.2, -0.1, 0.7]] {
            let a = arrow([0.0; 3], v, COMMAND_COLOR).unwrap();
            let o = &a["pose"]["orientation"];
            let q = ["x", "y", "z", "w"].map(|k| o[k].as_f64().unwrap() as f32);
            let x = rotate(q, [1.0, 0.0, 0.0]);
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            for i in 0..3 {
                assert!((x[i] - v[i] / n).abs() < 1e-5, "{v:?}: x axis goes to {x:?}");
            }
            let length = a["shaft_length"].as_f64().unwrap() + a["head_length"].as_f64().unwrap();
            assert!((length as f32 - n).abs() < 1e-5);
        }
        assert!(arrow([0.0; 3], [0.0; 3], COMMAND_COLOR).is_none());
        assert!(arrow([0.0; 3], [f32::NAN, 0.0, 0.0], COMMAND_COLOR).is_none());
    }

    #[test]
    fn times_split_into_seconds_and_nanoseconds() {
        assert_eq!(time(3_250_000_001), json!({ "sec": 3, "nsec": 250_000_001 }));
    }

    #[test]
    fn each_shape_becomes_its_primitive_in_its_links_frame() {
        let p = LinkPose { position: [0.1, 0.0, 0.0], rotation: [0.0, 0.0, 0.0, 1.0] };
        let shapes = vec![
            vec![LinkShape::Box { pose: p, size: [0.4, 0.2, 0.1] }],
            vec![],
            vec![
                LinkShape::Sphere { pose: p, radius: 0.05 },
                LinkShape::Cylinder { pose: p, radius: 0.02, length: 0.3 },
            ],
        ];
        let names = ["base", "hip", "foot"].map(String::from);
        let scene = robot_scene(5, &names, &shapes);
        let entities = scene["entities"].as_array().unwrap();
        assert_eq!(entities.len(), 2, "a link without shapes draws nothing");
        assert_eq!(entities[0]["frame_id"], "base");
        assert_eq!(entities[0]["cubes"][0]["size"]["x"].as_f64().unwrap() as f32, 0.4);
        assert_eq!(entities[1]["frame_id"], "foot");
        assert_eq!(entities[1]["spheres"][0]["size"]["z"].as_f64().unwrap() as f32, 0.1);
        assert_eq!(entities[1]["cylinders"][0]["size"]["z"].as_f64().unwrap() as f32, 0.3);
    }
}

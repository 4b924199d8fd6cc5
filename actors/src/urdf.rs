//! Loading a robot from a URDF file or string.
//!
//! Data flow: URDF text -> `urdf-rs` (XML, with its error text) -> checks done here
//! (mesh files exist, joint types supported; `package://` and `file://` mesh paths resolved
//! to files, see [`resolve_mesh`]) -> `rapier3d-urdf` (rigid bodies with the URDF inertias,
//! colliders from the `<collision>` primitives and STL/OBJ/DAE meshes, each mesh as its
//! convex hull unless [`MeshColliders::TriMesh`] is asked for, joints with their limits) -> [`RobotModel`], which every simulated environment clones into its own
//! physics world as a multibody (reduced coordinates: joint positions are exact state, not
//! the result of constraint solving).
//!
//! [`urdf_digest`] identifies the robot description on the wire: it is the SHA-256 of the
//! URDF text, so a learner can tell whether two actors simulate the same robot.

use std::path::{Path, PathBuf};

use rapier3d::prelude::{MeshConverter, RigidBodyBuilder};
use rapier3d_urdf::{UrdfLoaderOptions, UrdfRobot};

use crate::error::UrdfError;

/// The kind of a URDF joint that the simulator models.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum JointKind {
    /// Hinge with position limits (rad).
    Revolute,
    /// Hinge without limits (rad; the angle is not wrapped by the physics).
    Continuous,
    /// Slider with position limits (m).
    Prismatic,
    /// Rigid connection (no degree of freedom).
    Fixed,
}

impl JointKind {
    /// True for joints with one degree of freedom.
    pub(crate) fn is_movable(self) -> bool {
        !matches!(self, JointKind::Fixed)
    }

    /// True for joints whose coordinate is an angle (rad) rather than a length (m).
    pub(crate) fn is_angular(self) -> bool {
        matches!(self, JointKind::Revolute | JointKind::Continuous)
    }
}

/// One joint as the URDF describes it.
#[derive(Debug, Clone)]
pub struct JointSpec {
    /// URDF joint name.
    pub(crate) name: String,
    /// Joint type.
    pub(crate) kind: JointKind,
    /// Lower position limit (rad or m; `-inf` for continuous joints).
    #[cfg(test)]
    pub(crate) lower: f64,
    /// Upper position limit (rad or m; `+inf` for continuous joints).
    #[cfg(test)]
    pub(crate) upper: f64,
    /// Effort limit of the actuator, `<limit effort>` (N m or N).
    pub effort: f64,
    /// Viscous joint damping, `<dynamics damping>` (N m s/rad or N s/m; default 0).
    pub(crate) damping: f64,
    /// Dry joint friction, `<dynamics friction>` (N m or N; default 0).
    pub(crate) friction: f64,
    /// Index of this joint in the rapier-urdf joint list, `None` if it was merged away
    /// (a fixed joint to an empty link).
    pub(crate) rapier_index: Option<usize>,
}

/// A robot description, parsed once and instantiated in every environment.
#[derive(Debug, Clone)]
pub struct RobotModel {
    /// `<robot name>` from the URDF.
    pub(crate) name: String,
    /// Where the URDF came from: its path, or `builtin:<name>`.
    pub(crate) origin: String,
    /// SHA-256 of the URDF text, lower-case hex (64 characters).
    pub(crate) urdf_digest: String,
    /// All joints, in URDF order.
    pub(crate) joints: Vec<JointSpec>,
    /// Names of the links that have a rigid body, in the order of `rapier.links`.
    pub(crate) body_links: Vec<String>,
    /// Bodies, colliders and joints ready to insert into a physics world.
    pub(crate) rapier: UrdfRobot,
    /// The URDF text, for an engine that imports the file itself (MuJoCo).
    pub(crate) urdf_text: std::sync::Arc<str>,
    /// The folder relative mesh paths are resolved in.
    pub(crate) mesh_dir: PathBuf,
}

/// Options for turning a URDF into rigid bodies.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    /// Fix the root link to the world (default: `true`; set `false` for floating-base robots).
    pub(crate) fixed_base: bool,
    /// Folders searched for `package://NAME/...` mesh paths before `ROS_PACKAGE_PATH` and
    /// the URDF's own ancestors (see [`resolve_mesh`]).
    pub(crate) package_paths: Vec<PathBuf>,
    /// How collision meshes become colliders (default: convex hulls).
    pub(crate) mesh_colliders: MeshColliders,
}

/// The shape a collision mesh becomes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) enum MeshColliders {
    /// Its convex hull: fast contacts, what published robots' `*_convex.stl` meshes are
    /// made for. A triangle mesh of a real robot's links (thousands of triangles each) made
    /// the humanoid step at 4-7 environment steps/s.
    #[default]
    ConvexHull,
    /// The triangles as they are (exact, slow, and hollow: a triangle mesh has no inside).
    #[cfg(test)]
    TriMesh,
}

impl Default for LoadOptions {
    fn default() -> Self {
        Self { fixed_base: true, package_paths: Vec::new(), mesh_colliders: MeshColliders::ConvexHull }
    }
}

/// The file a `<mesh filename>` names.
///
/// - `package://NAME/REST`: `ROOT/NAME/REST` for the first ROOT that has it, searched in
///   `package_paths`, then the folders of the `ROS_PACKAGE_PATH` variable (':'-separated),
///   then the URDF's own folder and its ancestors, where an ancestor called NAME also
///   counts as the package itself (`.../NAME/REST`), so a description unpacked as
///   published loads with no flag at all.
/// - `file://PATH`: PATH.
/// - anything else: relative to the URDF's folder `mesh_dir` (or absolute).
///
/// Returns every path tried when none exists.
pub(crate) fn resolve_mesh(
    filename: &str,
    mesh_dir: &Path,
    package_paths: &[PathBuf],
) -> Result<PathBuf, Vec<PathBuf>> {
    if let Some(path) = filename.strip_prefix("file://") {
        let p = PathBuf::from(path);
        return if p.is_file() { Ok(p) } else { Err(vec![p]) };
    }
    let Some(rest) = filename.strip_prefix("package://") else {
        let p = mesh_dir.join(filename);
        return if p.is_file() { Ok(p) } else { Err(vec![p]) };
    };
    let (package, inner) = rest.split_once('/').unwrap_or((rest, ""));
    let mut tried = Vec::new();
    let ros: Vec<PathBuf> =
        std::env::var_os("ROS_PACKAGE_PATH").map(|v| std::env::split_paths(&v).collect()).unwrap_or_default();
    let mut candidates: Vec<PathBuf> =
        package_paths.iter().chain(&ros).map(|root| root.join(package).join(inner)).collect();
    let absolute = std::path::absolute(mesh_dir).unwrap_or_else(|_| mesh_dir.to_path_buf());
    for up in absolute.ancestors() {
        candidates.push(up.join(package).join(inner));
        if up.file_name().is_some_and(|n| n == package) {
            candidates.push(up.join(inner));
        }
    }
    for c in candidates {
        if c.is_file() {
            return Ok(c);
        }
        tried.push(c);
    }
    Err(tried)
}

/// SHA-256 of a URDF text as 64 lower-case hex characters.
pub(crate) fn urdf_digest(urdf_text: &str) -> String {
    rwm_protocol::spec::sha256_hex(urdf_text.as_bytes())
}

impl RobotModel {
    /// Loads a URDF file; meshes are looked up relative to the file's folder.
    pub(crate) fn from_file(path: &Path, options: LoadOptions) -> Result<Self, UrdfError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| UrdfError::Read { path: path.to_path_buf(), source })?;
        let mesh_dir = path.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
        Self::from_str(&text, &path.display().to_string(), &mesh_dir, options)
    }

    /// Loads a URDF text. `origin` names it in errors; meshes are looked up under `mesh_dir`.
    pub fn from_str(text: &str, origin: &str, mesh_dir: &Path, options: LoadOptions) -> Result<Self, UrdfError> {
        let robot = urdf_rs::read_from_string(text)
            .map_err(|e| UrdfError::Malformed { origin: origin.to_string(), message: e.to_string() })?;
        let robot = resolve_meshes(robot, origin, mesh_dir, &options.package_paths)?;
        let mut joints = Vec::with_capacity(robot.joints.len());
        for joint in &robot.joints {
            joints.push(joint_spec(joint, origin)?);
        }

        let loader = UrdfLoaderOptions {
            make_roots_fixed: options.fixed_base,
            // Bodies never sleep: a sleeping pendulum would ignore the actuator.
            rigid_body_blueprint: RigidBodyBuilder::dynamic().can_sleep(false),
            mesh_converter: Some(match options.mesh_colliders {
                MeshColliders::ConvexHull => MeshConverter::ConvexHull,
                #[cfg(test)]
                MeshColliders::TriMesh => MeshConverter::TriMesh,
            }),
            ..UrdfLoaderOptions::default()
        };
        let rapier = UrdfRobot::from_robot(&robot, loader, mesh_dir);
        for (index, joint) in rapier.joints.iter().enumerate() {
            if let Some(spec) = joints.get_mut(joint.source_urdf_joint_index()) {
                spec.rapier_index = Some(index);
            }
        }
        let body_links = rapier.links.iter().map(|link| robot.links[link.urdf_link_index].name.clone()).collect();
        Ok(Self {
            name: robot.name.clone(),
            origin: origin.to_string(),
            urdf_digest: urdf_digest(text),
            joints,
            body_links,
            rapier,
            urdf_text: text.into(),
            mesh_dir: mesh_dir.to_path_buf(),
        })
    }

    /// Names of the movable (one degree of freedom) joints, in URDF order.
    pub(crate) fn movable_joints(&self) -> Vec<String> {
        self.joints.iter().filter(|j| j.kind.is_movable()).map(|j| j.name.clone()).collect()
    }

    /// The movable joint called `name`, or an error that lists the movable joints.
    pub fn joint(&self, name: &str) -> Result<&JointSpec, UrdfError> {
        self.joints.iter().find(|j| j.name == name && j.kind.is_movable()).ok_or_else(|| UrdfError::MissingJoint {
            origin: self.origin.clone(),
            joint: name.to_string(),
            available: self.movable_joints(),
        })
    }

    /// Index of the body of link `name` in the rapier link list.
    pub(crate) fn body_index(&self, name: &str) -> Result<usize, UrdfError> {
        self.body_links.iter().position(|l| l == name).ok_or_else(|| UrdfError::MissingLink {
            origin: self.origin.clone(),
            link: name.to_string(),
            available: self.body_links.clone(),
        })
    }
}

fn joint_spec(joint: &urdf_rs::Joint, origin: &str) -> Result<JointSpec, UrdfError> {
    let kind = match joint.joint_type {
        urdf_rs::JointType::Revolute => JointKind::Revolute,
        urdf_rs::JointType::Continuous => JointKind::Continuous,
        urdf_rs::JointType::Prismatic => JointKind::Prismatic,
        urdf_rs::JointType::Fixed => JointKind::Fixed,
        ref other => {
            return Err(UrdfError::UnsupportedJoint {
                origin: origin.to_string(),
                joint: joint.name.clone(),
                kind: format!("{other:?}").to_lowercase(),
            })
        }
    };
    #[cfg(test)]
    let (lower, upper) = if kind == JointKind::Continuous {
        (f64::NEG_INFINITY, f64::INFINITY)
    } else {
        (joint.limit.lower, joint.limit.upper)
    };
    let (damping, friction) = joint.dynamics.as_ref().map_or((0.0, 0.0), |d| (d.damping, d.friction));
    Ok(JointSpec {
        name: joint.name.clone(),
        kind,
        #[cfg(test)]
        lower,
        #[cfg(test)]
        upper,
        effort: joint.limit.effort,
        damping,
        friction,
        rapier_index: None,
    })
}

/// Replaces every collision mesh's file name by the file it resolves to ([`resolve_mesh`]).
/// rapier-urdf skips a mesh it cannot load without telling; we refuse instead, so that a
/// robot never silently loses its collision shapes. Visual meshes are not loaded.
fn resolve_meshes(
    mut robot: urdf_rs::Robot,
    origin: &str,
    mesh_dir: &Path,
    package_paths: &[PathBuf],
) -> Result<urdf_rs::Robot, UrdfError> {
    for link in &mut robot.links {
        for collision in &mut link.collision {
            if let urdf_rs::Geometry::Mesh { filename, .. } = &mut collision.geometry {
                let extension =
                    Path::new(filename.as_str()).extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
                if !matches!(extension.as_deref(), Some("stl" | "obj" | "dae")) {
                    return Err(UrdfError::UnsupportedMesh {
                        origin: origin.to_string(),
                        link: link.name.clone(),
                        mesh: filename.clone(),
                    });
                }
                match resolve_mesh(filename, mesh_dir, package_paths) {
                    Ok(path) => *filename = path.display().to_string(),
                    Err(tried) => {
                        return Err(UrdfError::MissingMesh {
                            origin: origin.to_string(),
                            link: link.name.clone(),
                            mesh: filename.clone(),
                            resolved: tried.first().cloned().unwrap_or_default(),
                            tried: tried.len(),
                        })
                    }
                }
            }
        }
    }
    Ok(robot)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_LINKS: &str = r#"<robot name="arm">
  <link name="base"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="tip">
    <inertial><origin xyz="0 0 -0.5"/><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision>
  </link>
  <joint name="hinge" type="revolute">
    <parent link="base"/><child link="tip"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="3" velocity="5"/><dynamics damping="0.2"/>
  </joint>
</robot>"#;

    #[test]
    fn digest_is_sha256_hex() {
        // SHA-256("abc"), FIPS 180-2 test vector.
        assert_eq!(urdf_digest("abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    }

    #[test]
    fn reads_joints_limits_and_dynamics() {
        let model = RobotModel::from_str(TWO_LINKS, "test", Path::new("."), LoadOptions::default()).unwrap();
        assert_eq!(model.name, "arm");
        let hinge = model.joint("hinge").unwrap();
        assert_eq!(hinge.kind, JointKind::Revolute);
        assert_eq!((hinge.lower, hinge.upper, hinge.effort), (-1.0, 1.0, 3.0));
        assert_eq!(hinge.damping, 0.2);
        assert!(hinge.rapier_index.is_some());
        assert_eq!(model.urdf_digest, urdf_digest(TWO_LINKS));
    }

    #[test]
    fn missing_file_names_the_path() {
        let err = RobotModel::from_file(Path::new("/no/such/robot.urdf"), LoadOptions::default()).unwrap_err();
        let text = err.to_string();
        assert!(matches!(err, UrdfError::Read { .. }));
        assert!(text.contains("/no/such/robot.urdf"), "{text}");
    }

    #[test]
    fn malformed_xml_names_the_origin_and_the_parser_message() {
        let err = RobotModel::from_str("<robot name='x'><link", "bad.urdf", Path::new("."), LoadOptions::default())
            .unwrap_err();
        let text = err.to_string();
        assert!(matches!(err, UrdfError::Malformed { .. }));
        assert!(text.contains("bad.urdf") && text.contains("malformed"), "{text}");
    }

    #[test]
    fn missing_joint_lists_the_joints_that_exist() {
        let model = RobotModel::from_str(TWO_LINKS, "arm.urdf", Path::new("."), LoadOptions::default()).unwrap();
        let text = model.joint("knee").unwrap_err().to_string();
        assert!(text.contains("\"knee\"") && text.contains("[\"hinge\"]") && text.contains("arm.urdf"), "{text}");
    }

    #[test]
    fn missing_mesh_names_the_mesh_and_where_it_was_looked_for() {
        let urdf = TWO_LINKS.replace(r#"<box size="0.1 0.1 0.1"/>"#, r#"<mesh filename="meshes/tip.stl"/>"#);
        let err =
            RobotModel::from_str(&urdf, "arm.urdf", Path::new("/tmp/nowhere"), LoadOptions::default()).unwrap_err();
        let text = err.to_string();
        assert!(matches!(err, UrdfError::MissingMesh { .. }));
        assert!(text.contains("meshes/tip.stl") && text.contains("/tmp/nowhere/meshes/tip.stl"), "{text}");
    }

    #[test]
    fn loads_an_obj_collision_mesh() {
        let dir = tempfile::tempdir().unwrap();
        // A unit cube as a Wavefront OBJ.
        let obj = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
                   f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\n\
                   f 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n";
        std::fs::write(dir.path().join("cube.obj"), obj).unwrap();
        let urdf = TWO_LINKS.replace(r#"<box size="0.1 0.1 0.1"/>"#, r#"<mesh filename="cube.obj"/>"#);
        let path = dir.path().join("arm.urdf");
        std::fs::write(&path, urdf).unwrap();
        let model = RobotModel::from_file(&path, LoadOptions::default()).unwrap();
        let tip = model.body_index("tip").unwrap();
        assert_eq!(model.rapier.links[tip].colliders.len(), 1, "the mesh became a collider");
    }

    /// A binary STL of the axis-aligned box [0, size]^3: 12 triangles.
    fn box_stl(size: f32) -> Vec<u8> {
        let corner = |i: usize| [(i & 1) as f32 * size, ((i >> 1) & 1) as f32 * size, ((i >> 2) & 1) as f32 * size];
        let faces: [[usize; 3]; 12] = [
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        let mut bytes = vec![0u8; 80];
        bytes.extend_from_slice(&(faces.len() as u32).to_le_bytes());
        for face in faces {
            bytes.extend_from_slice(&[0u8; 12]); // normal: recomputed by readers
            for v in face {
                for x in corner(v) {
                    bytes.extend_from_slice(&x.to_le_bytes());
                }
            }
            bytes.extend_from_slice(&[0u8; 2]);
        }
        bytes
    }

    #[test]
    fn loads_an_stl_collision_mesh_at_its_size() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("tip.stl"), box_stl(0.1)).unwrap();
        let urdf = TWO_LINKS.replace(r#"<box size="0.1 0.1 0.1"/>"#, r#"<mesh filename="tip.stl"/>"#);
        assert!(urdf.contains("tip.stl"));
        let path = dir.path().join("arm.urdf");
        std::fs::write(&path, urdf).unwrap();
        let model = RobotModel::from_file(&path, LoadOptions::default()).unwrap();
        let tip = model.body_index("tip").unwrap();
        assert_eq!(model.rapier.links[tip].colliders.len(), 1, "the STL became a collider");
        // The collider has the mesh's size: a 0.1 m box (its AABB is 0.1 m wide).
        let collider = &model.rapier.links[tip].colliders[0].collider;
        let aabb = collider.shape().compute_local_aabb();
        let extent = aabb.maxs - aabb.mins;
        assert!((extent.x - 0.1).abs() < 1e-4 && (extent.z - 0.1).abs() < 1e-4, "{extent:?}");
    }

    /// `package://NAME/...` resolves from the URDF's own ancestors (a description unpacked as
    /// published), from a given search path, and otherwise names where it looked.
    #[test]
    fn package_paths_resolve_as_ros_does() {
        let dir = tempfile::tempdir().unwrap();
        let pkg = dir.path().join("share").join("my_robot_description");
        std::fs::create_dir_all(pkg.join("meshes")).unwrap();
        std::fs::create_dir_all(pkg.join("urdf")).unwrap();
        std::fs::write(pkg.join("meshes/tip.stl"), box_stl(0.1)).unwrap();
        let urdf = TWO_LINKS.replace(
            r#"<box size="0.1 0.1 0.1"/>"#,
            r#"<mesh filename="package://my_robot_description/meshes/tip.stl"/>"#,
        );
        let path = pkg.join("urdf/arm.urdf");
        std::fs::write(&path, &urdf).unwrap();
        let model = RobotModel::from_file(&path, LoadOptions::default()).unwrap();
        assert_eq!(model.rapier.links[model.body_index("tip").unwrap()].colliders.len(), 1);
        assert_eq!(model.urdf_digest, urdf_digest(&urdf), "the digest is of the file as published");
        // The same URDF elsewhere: found through package_paths, else refused with the places tried.
        let elsewhere = dir.path().join("arm.urdf");
        std::fs::write(&elsewhere, &urdf).unwrap();
        let err = RobotModel::from_file(&elsewhere, LoadOptions::default()).unwrap_err().to_string();
        assert!(
            err.contains("package://my_robot_description/meshes/tip.stl") && err.contains("package_paths"),
            "{err}"
        );
        let options = LoadOptions { package_paths: vec![dir.path().join("share")], ..LoadOptions::default() };
        assert!(RobotModel::from_file(&elsewhere, options).is_ok());
    }

    /// A collision mesh becomes its convex hull by default: a hull of the box's 8 corners.
    #[test]
    fn meshes_become_convex_hulls_unless_asked_otherwise() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("tip.stl"), box_stl(0.1)).unwrap();
        let urdf = TWO_LINKS.replace(r#"<box size="0.1 0.1 0.1"/>"#, r#"<mesh filename="tip.stl"/>"#);
        let path = dir.path().join("arm.urdf");
        std::fs::write(&path, urdf).unwrap();
        let shape_of = |options: LoadOptions| {
            let model = RobotModel::from_file(&path, options).unwrap();
            let tip = model.body_index("tip").unwrap();
            model.rapier.links[tip].colliders[0].collider.shape().shape_type()
        };
        assert_eq!(shape_of(LoadOptions::default()), rapier3d::geometry::ShapeType::ConvexPolyhedron);
        let exact = LoadOptions { mesh_colliders: MeshColliders::TriMesh, ..LoadOptions::default() };
        assert_eq!(shape_of(exact), rapier3d::geometry::ShapeType::TriMesh);
    }

    #[test]
    fn unsupported_joint_type_is_refused() {
        let urdf = TWO_LINKS.replace(r#"type="revolute""#, r#"type="floating""#);
        let err = RobotModel::from_str(&urdf, "arm.urdf", Path::new("."), LoadOptions::default()).unwrap_err();
        assert!(err.to_string().contains("floating"), "{err}");
    }
}

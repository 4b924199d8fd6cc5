//! Errors of the crate: one enum per stage (loading a URDF, binding a task to a robot,
//! stepping a robot), and [`ActorError`] that the entry points return.
//!
//! Every message names the value that was wrong and says what to do about it.

use std::path::PathBuf;

/// What can go wrong while loading a robot description.
#[derive(Debug, thiserror::Error)]
pub enum UrdfError {
    /// The URDF file could not be read.
    #[error("cannot read URDF file {path}: {source}; check the path (relative paths start at the working directory)")]
    Read {
        /// The path that was given.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The text is not a valid URDF document.
    #[error("URDF {origin} is malformed: {message}; fix the XML (urdf-rs needs <robot name=..>, named links, and joints with parent, child and type)")]
    Malformed {
        /// Where the text came from (file path or built-in robot name).
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A collision mesh named in the URDF does not exist on disk.
    #[error("URDF {origin}: link {link:?} names the collision mesh {mesh:?}, looked up as {resolved} (and {tried} places in all), which does not exist; put the mesh there or fix <mesh filename=..> (a plain path is read relative to the URDF's folder; for package://NAME/... list the folder holding NAME in the binding file's package_paths or in ROS_PACKAGE_PATH)")]
    MissingMesh {
        /// Where the URDF came from.
        origin: String,
        /// The link whose collision uses the mesh.
        link: String,
        /// The file name as written in the URDF.
        mesh: String,
        /// The first path it was looked up at.
        resolved: PathBuf,
        /// How many paths were tried.
        tried: usize,
    },
    /// A mesh has a format no loader is compiled in for.
    #[error(
        "URDF {origin}: link {link:?} uses the mesh {mesh:?}, whose format is not supported; use .stl, .obj or .dae"
    )]
    UnsupportedMesh {
        /// Where the URDF came from.
        origin: String,
        /// The link whose collision uses the mesh.
        link: String,
        /// The file name as written in the URDF.
        mesh: String,
    },
    /// A joint type that the simulator does not model with one degree of freedom.
    #[error("URDF {origin}: joint {joint:?} has type {kind}, which is not supported; use revolute, continuous, prismatic or fixed joints")]
    UnsupportedJoint {
        /// Where the URDF came from.
        origin: String,
        /// The joint's name.
        joint: String,
        /// The URDF joint type.
        kind: String,
    },
    /// A joint the task needs is not in the URDF.
    #[error("URDF {origin} has no movable joint {joint:?} (the task needs it); the movable joints are {available:?}")]
    MissingJoint {
        /// Where the URDF came from.
        origin: String,
        /// The joint the task asked for.
        joint: String,
        /// The movable joints that exist.
        available: Vec<String>,
    },
    /// A task's joints and links, checked all at once against a URDF: every missing one is
    /// named.
    #[error("URDF {origin} lacks what task {task} needs: missing joints {missing_joints:?}, missing links {missing_links:?}; the URDF's movable joints are {:?} and its links with bodies are {:?}; bind the task's roles to the robot's own names with a binding file (--binding, see actors/robots/*.binding.toml), or choose another --task", .available.0, .available.1)]
    TaskMismatch {
        /// Where the URDF came from.
        origin: String,
        /// The task's name.
        task: String,
        /// Movable joints the task drives or reads that the URDF lacks.
        missing_joints: Vec<String>,
        /// Links the task reads (base, contact links, tracked points) that the URDF lacks.
        missing_links: Vec<String>,
        /// The URDF's movable joints and its links with bodies (boxed: keeps the error small).
        available: Box<(Vec<String>, Vec<String>)>,
    },
    /// A link the task needs is not in the URDF (or was merged away because it was empty).
    #[error(
        "URDF {origin} has no link {link:?} with a body (the task reads a point on it); the links are {available:?}"
    )]
    MissingLink {
        /// Where the URDF came from.
        origin: String,
        /// The link the task asked for.
        link: String,
        /// The links that have bodies.
        available: Vec<String>,
    },
    /// An actuated joint without a usable effort limit.
    #[error("URDF {origin}: joint {joint:?} is actuated by the task but its <limit effort> is {effort}; give it a positive effort limit (N m or N)")]
    NoEffortLimit {
        /// Where the URDF came from.
        origin: String,
        /// The joint's name.
        joint: String,
        /// The effort limit read.
        effort: f64,
    },
    /// The task's floating base is not the root link of the URDF tree.
    #[error("URDF {origin}: the task's base link {link:?} is not the root of the kinematic tree (the root is {root:?}); name the root link as the base, or reorder the URDF so that the base is the root")]
    BaseNotRoot {
        /// Where the URDF came from.
        origin: String,
        /// The base link the task asked for.
        link: String,
        /// The root link of the URDF.
        root: String,
    },
    /// The physics engine did not build a joint (e.g. it closes a kinematic loop).
    #[error("URDF {origin}: joint {joint:?} could not be inserted as a multibody joint (a kinematic loop?); robots must be kinematic trees")]
    NotATree {
        /// Where the URDF came from.
        origin: String,
        /// The joint's name.
        joint: String,
    },
}

/// What can go wrong while stepping a robot.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The action buffer has the wrong length.
    #[error("actions have {got} values but the robot needs num_envs x act_dim = {num_envs} x {act_dim} = {expected}")]
    ActionShape {
        /// Values given.
        got: usize,
        /// Values needed.
        expected: usize,
        /// Number of environments.
        num_envs: usize,
        /// Action dimension.
        act_dim: usize,
    },
    /// An action is NaN or infinite.
    #[error("action {index} of environment {env} is {value}; actions must be finite (they are clipped to [-1, 1])")]
    NonFiniteAction {
        /// Environment index.
        env: usize,
        /// Index within the action vector.
        index: usize,
        /// The value.
        value: f32,
    },
    /// The robot backend failed (hardware, bridge, connection).
    #[error("robot backend failed: {0}")]
    Backend(String),
}

/// The error of the crate's entry points ([`crate::robot_by_name`], [`crate::task_by_name`]).
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// Loading the URDF or binding the task to it failed.
    #[error(transparent)]
    Urdf(#[from] UrdfError),
    /// No task has this name.
    #[error("unknown task {name:?}; known tasks: {known:?}")]
    UnknownTask {
        /// The name given.
        name: String,
        /// The tasks that exist.
        known: Vec<&'static str>,
    },
    /// No built-in robot has this name, and it is not a path to a .urdf file.
    #[error("unknown robot {name:?}: not a built-in robot ({known:?}) and not a path ending in .urdf")]
    UnknownRobot {
        /// The name given.
        name: String,
        /// The built-in robots.
        known: Vec<&'static str>,
    },
    /// A URDF path was given without saying which task to run on it.
    #[error("robot {path:?} is a URDF file, so a task must be named too; known tasks: {known:?}")]
    TaskRequired {
        /// The path given.
        path: String,
        /// The tasks that exist.
        known: Vec<&'static str>,
    },
    /// A robot binding file that does not parse or does not fit its task.
    #[error("robot binding {path}: {message}")]
    Binding {
        /// The binding file.
        path: PathBuf,
        /// What is wrong, naming the key.
        message: String,
    },
    /// A configuration value is out of range.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A physics engine outside this process could not start or stopped.
    #[error("physics engine: {0}")]
    Engine(String),
}

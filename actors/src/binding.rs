//! Robot bindings: a small TOML file that binds a task's roles to a robot's own names and
//! numbers, so that a robot description runs a task as published, without editing it.
//!
//! ```toml
//! task = "anymal_velocity"
//! package_paths = ["../share"]        # folders holding package://NAME/... (relative to this file)
//! joints = ["LF_HAA", "LF_HFE", ...]  # actuated joints, in the task's order
//! default_pose = [0.0, 0.4, -0.8, ...]
//! base_link = "base"
//! feet = ["LF_FOOT", "RF_FOOT", "LH_FOOT", "RH_FOOT"]
//! undesired_contacts = ["LF_THIGH", "RF_THIGH", "LH_THIGH", "RH_THIGH"]
//! kp = 80.0
//! kd = 5.0
//! ```
//!
//! Every key but `task` is optional and keeps the task's own default (the built-in
//! robot's names and numbers) when left out. Which keys a task reads, and how many values
//! each must have, is checked when the task is built ([`crate::sim_task_with_binding`]),
//! and the check before start ([`crate::check::check_robot`]) then looks at the robot.
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::ActorError;

/// A task's roles bound to one robot's names and numbers.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotBinding {
    /// The task the roles are of, e.g. `anymal_velocity`.
    pub task: String,
    /// Folders searched for `package://NAME/...` meshes, relative to the binding file.
    #[serde(default)]
    pub(crate) package_paths: Vec<PathBuf>,
    /// Actuated joints, in the order of the task's action and joint vectors.
    #[serde(default)]
    pub(crate) joints: Vec<String>,
    /// Joint targets for a zero action (rad or m), one per joint.
    pub(crate) default_pose: Option<Vec<f32>>,
    /// The floating base link (legged tasks).
    pub(crate) base_link: Option<String>,
    /// The links whose ground contact is foot contact (legged tasks: one per leg).
    pub(crate) feet: Option<Vec<String>>,
    /// Links whose ground contact the task penalizes (the quadruped's thighs).
    pub(crate) undesired_contacts: Option<Vec<String>>,
    /// PD stiffness (N m/rad or N/m) of every actuated joint.
    pub(crate) kp: Option<f32>,
    /// PD damping (N m s/rad or N s/m).
    pub(crate) kd: Option<f32>,
    /// Effort limits (N m or N), one per joint, in place of the URDF's `<limit effort>`.
    pub(crate) effort_limits: Option<Vec<f32>>,
    /// Reflected rotor inertia of every actuator (kg m^2 or kg).
    pub(crate) armature: Option<f32>,
    /// Target change per unit action (rad or m).
    pub(crate) action_scale: Option<f32>,
    /// Physics steps per control step (the control period is the task's).
    pub(crate) substeps: Option<usize>,
    /// The link that carries the tool centre point (reach).
    pub(crate) end_effector: Option<String>,
    /// The tool centre point in that link's frame (m).
    pub(crate) end_effector_offset: Option<[f32; 3]>,
    /// The tool frame's orientation in that link's frame, roll, pitch, yaw (rad, URDF
    /// convention): its z axis points out of the flange, and at the default pose its x axis
    /// should point along -x of the base (reach).
    pub(crate) end_effector_rpy: Option<[f32; 3]>,
    /// The link whose origin is the privileged elbow position (reach).
    pub(crate) elbow: Option<String>,
    /// The file it was read from (`None` when built in code).
    #[serde(skip)]
    pub(crate) origin: Option<PathBuf>,
}

impl RobotBinding {
    /// Reads a binding file; errors name the file and the key.
    pub fn load(path: &Path) -> Result<Self, ActorError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ActorError::Binding { path: path.to_path_buf(), message: format!("cannot read it: {e}") })?;
        let mut binding: RobotBinding = toml::from_str(&text)
            .map_err(|e| ActorError::Binding { path: path.to_path_buf(), message: e.to_string() })?;
        binding.origin = Some(path.to_path_buf());
        Ok(binding)
    }

    /// `package_paths`, made absolute against the binding file's folder.
    pub(crate) fn package_paths(&self) -> Vec<PathBuf> {
        let base = self.origin.as_deref().and_then(Path::parent).unwrap_or(Path::new("."));
        self.package_paths.iter().map(|p| base.join(p)).collect()
    }

    /// How the robot description is loaded under `binding` (its package search paths).
    pub(crate) fn load_options(binding: Option<&RobotBinding>) -> crate::LoadOptions {
        crate::LoadOptions { package_paths: binding.map(Self::package_paths).unwrap_or_default(), ..Default::default() }
    }

    /// An error about this binding's key `key`.
    pub(crate) fn error(&self, key: &str, message: impl std::fmt::Display) -> ActorError {
        ActorError::Binding {
            path: self.origin.clone().unwrap_or_else(|| PathBuf::from("<binding>")),
            message: format!("{key}: {message}"),
        }
    }

    /// Checks that `values` (when given) has `want` entries, naming the key.
    pub(crate) fn check_len<T>(&self, key: &str, values: Option<&[T]>, want: usize) -> Result<(), ActorError> {
        match values {
            Some(v) if v.len() != want => {
                Err(self.error(key, format!("has {} entries; task {} needs {want}, in its order", v.len(), self.task)))
            }
            _ => Ok(()),
        }
    }
}

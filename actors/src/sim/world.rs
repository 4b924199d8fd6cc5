//! One simulated environment's physics: a rapier world holding one robot (as a multibody,
//! reduced coordinates) and a ground plane, gravity -9.81 m/s^2 along z, stepped at 200 Hz.
//!
//! The world knows nothing of tasks: it is bound to a list of joint names (the order of
//! every joint vector it reads or writes) and a list of points on links (whose world
//! positions it reports). Joint efforts are applied as equal and opposite wrenches on the
//! two bodies of the joint, so they act on that joint's degree of freedom alone:
//! - revolute: torque `+tau * axis` on the child body, `-tau * axis` on the parent;
//! - prismatic: force `+f * axis` on the child, `-f * axis` on the parent, both at the
//!   joint anchor, so the pair has no moment.
//!
//! The multibody maps these body wrenches to generalized forces through its Jacobians
//! (J^T w), which for such a pair is exactly `tau` on the joint's coordinate.

use rapier3d::prelude::{
    ColliderBuilder, MultibodyJointHandle, PhysicsWorld, RigidBodyBuilder, RigidBodyHandle, Vector,
};
use rapier3d_urdf::UrdfMultibodyOptions;

use crate::error::UrdfError;
use crate::urdf::{JointKind, RobotModel};

/// Physics settings of one environment.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Physics step (default: 1/200 s).
    pub physics_dt: f32,
    /// Gravity (default: `[0, 0, -9.81]` m/s^2).
    pub gravity: [f32; 3],
    /// Half extents of the ground cuboid, whose top face is the plane z = 0
    /// (default: `[20, 20, 0.05]` m).
    pub ground_half_extents: [f32; 3],
}

impl Default for SimConfig {
    fn default() -> Self {
        Self { physics_dt: 1.0 / 200.0, gravity: [0.0, 0.0, -9.81], ground_half_extents: [20.0, 20.0, 0.05] }
    }
}

/// A point fixed on a link whose world position the world reports.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackedPoint {
    /// URDF link name.
    pub link: String,
    /// Position in the link frame (m).
    pub local: [f32; 3],
}

/// A joint of the robot bound to the physics objects that realize it.
#[derive(Debug, Clone, Copy)]
struct BoundJoint {
    handle: MultibodyJointHandle,
    /// Index of the free axis in rapier's 6-vector of joint coordinates.
    coord: usize,
    angular: bool,
    parent: RigidBodyHandle,
    child: RigidBodyHandle,
    /// Joint axis in the child body frame (unit).
    axis_in_child: Vector,
    /// Joint anchor in the child body frame (m).
    anchor_in_child: Vector,
}

/// The physics of one environment.
pub struct SimWorld {
    physics: PhysicsWorld,
    joints: Vec<BoundJoint>,
    points: Vec<(RigidBodyHandle, Vector)>,
}

impl SimWorld {
    /// Builds a world holding `model` above a ground plane, bound to the movable joints
    /// `joint_names` (in that order) and to the points `points`.
    pub fn new(
        model: &RobotModel,
        joint_names: &[String],
        points: &[TrackedPoint],
        config: &SimConfig,
    ) -> Result<Self, UrdfError> {
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::from_array(config.gravity);
        physics.integration_parameters.dt = config.physics_dt;

        let [hx, hy, hz] = config.ground_half_extents;
        let ground = physics.bodies.insert(RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -hz)));
        physics.colliders.insert_with_parent(ColliderBuilder::cuboid(hx, hy, hz).build(), ground, &mut physics.bodies);

        let handles = model.rapier.clone().insert_using_multibody_joints(
            &mut physics.bodies,
            &mut physics.colliders,
            &mut physics.multibody_joints,
            UrdfMultibodyOptions::DISABLE_SELF_CONTACTS,
        );

        // A multibody learns that its root is fixed (and drops the root's 6 free coordinates,
        // which renumbers the others) at its first forward kinematics: do it now.
        for joint in &handles.joints {
            if let Some((multibody, _)) = joint.joint.and_then(|h| physics.multibody_joints.get_mut(h)) {
                multibody.forward_kinematics(&physics.bodies, true);
                multibody.update_rigid_bodies(&mut physics.bodies, true);
            }
        }

        // The URDF's joint damping and friction replace rapier's default damping.
        let mut multibody_handles = vec![None; model.joints.len()];
        for (i, spec) in model.joints.iter().enumerate() {
            if !spec.kind.is_movable() {
                continue;
            }
            let not_a_tree = || UrdfError::NotATree { origin: model.origin.clone(), joint: spec.name.clone() };
            let index = spec.rapier_index.ok_or_else(not_a_tree)?;
            let handle = handles.joints[index].joint.ok_or_else(not_a_tree)?;
            let (multibody, link_id) = physics.multibody_joints.get_mut(handle).ok_or_else(not_a_tree)?;
            let assembly_id = multibody.link(link_id).ok_or_else(not_a_tree)?.assembly_id();
            multibody.damping_mut()[assembly_id] = spec.damping as f32;
            multibody.frictions_mut()[assembly_id] = spec.friction as f32;
            multibody_handles[i] = Some((index, handle));
        }

        let mut joints = Vec::with_capacity(joint_names.len());
        for name in joint_names {
            let spec = model.joint(name)?;
            let position = model.joints.iter().position(|j| j.name == *name).and_then(|i| multibody_handles[i]);
            let Some((index, handle)) = position else {
                return Err(UrdfError::NotATree { origin: model.origin.clone(), joint: name.clone() });
            };
            let not_a_tree = || UrdfError::NotATree { origin: model.origin.clone(), joint: name.clone() };
            let (multibody, link_id) = physics.multibody_joints.get(handle).ok_or_else(not_a_tree)?;
            let link = multibody.link(link_id).ok_or_else(not_a_tree)?;
            let data = &link.joint.data;
            let free = (0..6).find(|a| data.locked_axes.bits() & (1 << a) == 0).ok_or_else(not_a_tree)?;
            let unit = match free % 3 {
                0 => Vector::X,
                1 => Vector::Y,
                _ => Vector::Z,
            };
            joints.push(BoundJoint {
                handle,
                coord: free,
                angular: spec.kind.is_angular(),
                parent: handles.joints[index].link1,
                child: handles.joints[index].link2,
                axis_in_child: data.local_frame2.rotation * unit,
                anchor_in_child: data.local_frame2.translation,
            });
            debug_assert_eq!(spec.kind == JointKind::Prismatic, free < 3);
        }

        let mut bound_points = Vec::with_capacity(points.len());
        for point in points {
            let body = handles.links[model.body_index(&point.link)?].body;
            bound_points.push((body, Vector::from_array(point.local)));
        }
        Ok(Self { physics, joints, points: bound_points })
    }

    /// Number of bound joints.
    pub fn num_joints(&self) -> usize {
        self.joints.len()
    }

    /// Physics step (s).
    pub fn dt(&self) -> f32 {
        self.physics.integration_parameters.dt
    }

    /// Joint positions q (rad or m) and velocities qdot (rad/s or m/s) of the bound joints.
    ///
    /// Shape: `q`, `qdot`: `[num_joints]`.
    pub fn joint_state(&self, q: &mut [f32], qdot: &mut [f32]) {
        for (j, joint) in self.joints.iter().enumerate() {
            if let Some((multibody, link_id)) = self.physics.multibody_joints.get(joint.handle) {
                if let Some(link) = multibody.link(link_id) {
                    q[j] = link.joint.coords()[joint.coord];
                    qdot[j] = multibody.generalized_velocity()[link.assembly_id()];
                }
            }
        }
    }

    /// Teleports the bound joints to positions `q` with velocities `qdot` (other joints
    /// keep theirs) and clears the applied efforts.
    ///
    /// Shape: `q`, `qdot`: `[num_joints]`.
    pub fn set_joint_state(&mut self, q: &[f32], qdot: &[f32]) {
        let physics = &mut self.physics;
        for (j, joint) in self.joints.iter().enumerate() {
            let Some((multibody, link_id)) = physics.multibody_joints.get_mut(joint.handle) else {
                continue;
            };
            let Some((current, assembly_id)) =
                multibody.link(link_id).map(|l| (l.joint.coords()[joint.coord], l.assembly_id()))
            else {
                continue;
            };
            let mut displacement = vec![0.0; multibody.ndofs()];
            displacement[assembly_id] = q[j] - current;
            multibody.apply_displacements(&displacement);
            multibody.generalized_velocity_mut()[assembly_id] = qdot[j];
            multibody.forward_kinematics(&physics.bodies, false);
            multibody.update_rigid_bodies(&mut physics.bodies, true);
        }
        for joint in &self.joints {
            for body in [joint.parent, joint.child] {
                if let Some(rb) = physics.bodies.get_mut(body) {
                    rb.reset_forces(true);
                    rb.reset_torques(true);
                }
            }
        }
    }

    /// Sets the efforts (N m or N) that act on the bound joints during the next
    /// [`Self::step`]s, replacing the previous ones.
    ///
    /// Shape: `efforts`: `[num_joints]`.
    pub fn set_joint_efforts(&mut self, efforts: &[f32]) {
        let bodies = &mut self.physics.bodies;
        for joint in &self.joints {
            for body in [joint.parent, joint.child] {
                if let Some(rb) = bodies.get_mut(body) {
                    rb.reset_forces(false);
                    rb.reset_torques(false);
                }
            }
        }
        for (joint, &effort) in self.joints.iter().zip(efforts) {
            let Some(child_pose) = bodies.get(joint.child).map(|rb| *rb.position()) else {
                continue;
            };
            let axis = child_pose.rotation * joint.axis_in_child;
            if joint.angular {
                // Reaction torques: the pair acts on this joint's angle only.
                if let Some(rb) = bodies.get_mut(joint.child) {
                    rb.add_torque(axis * effort, true);
                }
                if let Some(rb) = bodies.get_mut(joint.parent) {
                    rb.add_torque(-axis * effort, true);
                }
            } else {
                // Action and reaction at the same point: no moment on the pair.
                let anchor = child_pose.transform_point(joint.anchor_in_child);
                if let Some(rb) = bodies.get_mut(joint.child) {
                    rb.add_force_at_point(axis * effort, anchor, true);
                }
                if let Some(rb) = bodies.get_mut(joint.parent) {
                    rb.add_force_at_point(-axis * effort, anchor, true);
                }
            }
        }
    }

    /// Advances the physics by one step ([`SimConfig::physics_dt`]).
    pub fn step(&mut self) {
        self.physics.step();
    }

    /// World positions (m) of the tracked points.
    ///
    /// Shape: `out`: `[num_points]`.
    pub fn point_positions(&self, out: &mut [[f32; 3]]) {
        for (slot, (body, local)) in out.iter_mut().zip(&self.points) {
            if let Some(rb) = self.physics.bodies.get(*body) {
                *slot = rb.position().transform_point(*local).to_array();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::actuator::PdActuator;
    use crate::urdf::LoadOptions;
    use std::path::Path;

    /// A 1 kg point-like mass on a massless-ish rod of 0.5 m: I = m l^2 about the hinge.
    const HINGE: &str = r#"<robot name="hinge">
  <link name="base"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="arm"><inertial><origin xyz="0 0 -0.5"/><mass value="1"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <joint name="hinge" type="continuous"><origin xyz="0 0 1"/><parent link="base"/><child link="arm"/><axis xyz="0 1 0"/><limit effort="20" velocity="50"/></joint>
</robot>"#;

    const SLIDER: &str = r#"<robot name="slider">
  <link name="base"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="cart"><inertial><mass value="2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <joint name="slide" type="prismatic"><origin xyz="0 0 1"/><parent link="base"/><child link="cart"/><axis xyz="1 0 0"/><limit lower="-5" upper="5" effort="10" velocity="10"/></joint>
</robot>"#;

    fn world(urdf: &str, joint: &str) -> SimWorld {
        let model = RobotModel::from_str(urdf, "test", Path::new("."), LoadOptions::default()).unwrap();
        let points = [TrackedPoint { link: "base".into(), local: [0.0; 3] }];
        SimWorld::new(&model, &[joint.to_string()], &points, &SimConfig::default()).unwrap()
    }

    /// Runs `steps` physics steps under the PD actuator; returns the last (q, qdot, effort).
    fn hold(world: &mut SimWorld, pd: &PdActuator, target: f32, steps: usize) -> (f32, f32, f32) {
        let (mut q, mut qd, mut tau) = ([0.0], [0.0], 0.0);
        for _ in 0..steps {
            world.joint_state(&mut q, &mut qd);
            tau = pd.effort(target, q[0], qd[0]);
            world.set_joint_efforts(&[tau]);
            world.step();
        }
        world.joint_state(&mut q, &mut qd);
        (q[0], qd[0], tau)
    }

    #[test]
    fn positive_torque_turns_the_joint_positively_at_the_rate_newton_predicts() {
        let mut w = world(HINGE, "hinge");
        // Start horizontal-free: upright is unstable, so test from q = 0 (hanging) with
        // gravity producing no torque there; a torque of 0.25 N m on I ~= 0.251 kg m^2.
        w.set_joint_efforts(&[0.25]);
        for _ in 0..10 {
            w.step();
        }
        let (mut q, mut qd) = ([0.0], [0.0]);
        w.joint_state(&mut q, &mut qd);
        let alpha = 0.25 / (1.0 * 0.25 + 0.001);
        let t = 10.0 * w.dt();
        assert!(qd[0] > 0.0 && q[0] > 0.0, "q {} qdot {}", q[0], qd[0]);
        assert!((qd[0] - alpha * t).abs() < 0.1 * alpha * t, "qdot {} expected {}", qd[0], alpha * t);
    }

    #[test]
    fn pd_holds_a_revolute_joint_at_its_target() {
        let mut w = world(HINGE, "hinge");
        let pd = PdActuator { kp: 60.0, kd: 4.0, effort: 20.0, wrap_error: false };
        let (q, qd, tau) = hold(&mut w, &pd, 0.8, 600);
        // At rest the PD torque balances gravity, m g l sin(q) with m g l = 9.81 * 0.5,
        // and the steady-state error is tau / Kp.
        assert!((tau - 9.81 * 0.5 * q.sin()).abs() < 0.02, "tau {tau} at q {q}");
        assert!((q - (0.8 - tau / 60.0)).abs() < 1e-3, "q {q}");
        assert!(qd.abs() < 1e-3, "qdot {qd}");
    }

    #[test]
    fn effort_limit_really_limits() {
        let mut w = world(HINGE, "hinge");
        // A saturated PD gives a constant 2 N m. From rest at q = 0 the arm swings (no
        // damping) up to the angle where the work equals the potential energy:
        // tau * q = m g l (1 - cos q), far below the target 1.5 rad.
        let pd = PdActuator { kp: 100.0, kd: 5.0, effort: 2.0, wrap_error: false };
        let mut max_q: f32 = 0.0;
        let (mut q, mut qd) = ([0.0], [0.0]);
        for _ in 0..1000 {
            w.joint_state(&mut q, &mut qd);
            let tau = pd.effort(1.5, q[0], qd[0]);
            assert!(tau.abs() <= 2.0);
            w.set_joint_efforts(&[tau]);
            w.step();
            max_q = max_q.max(q[0]);
        }
        let mgl = 9.81 * 0.5;
        let (mut lo, mut hi) = (0.1f32, 3.0f32);
        for _ in 0..50 {
            let mid = 0.5 * (lo + hi);
            if 2.0 * mid > mgl * (1.0 - mid.cos()) {
                lo = mid
            } else {
                hi = mid
            }
        }
        assert!((max_q - lo).abs() < 0.02, "swings to {max_q}, energy says {lo}");
    }

    #[test]
    fn pd_holds_a_prismatic_joint_and_the_effort_limit_caps_acceleration() {
        let mut w = world(SLIDER, "slide");
        let pd = PdActuator { kp: 50.0, kd: 20.0, effort: 10.0, wrap_error: false };
        // First step: saturated force 10 N on 2 kg -> 5 m/s^2.
        let (_, qd, tau) = hold(&mut w, &pd, 1.0, 1);
        assert_eq!(tau, 10.0);
        assert!((qd - 5.0 * w.dt()).abs() < 1e-3, "qdot {qd}");
        let (q, qd, _) = hold(&mut w, &pd, 1.0, 2000);
        assert!((q - 1.0).abs() < 1e-3 && qd.abs() < 1e-3, "q {q} qdot {qd}");
    }

    #[test]
    fn set_joint_state_teleports() {
        let mut w = world(HINGE, "hinge");
        w.set_joint_state(&[1.0], &[-2.0]);
        let (mut q, mut qd) = ([0.0], [0.0]);
        w.joint_state(&mut q, &mut qd);
        assert_eq!((q[0], qd[0]), (1.0, -2.0));
        let mut p = [[0.0; 3]];
        w.point_positions(&mut p);
        assert!(p[0][2].abs() < 1e-6, "base origin at z = 0, got {:?}", p[0]);
    }
}

//! One simulated environment's physics: a rapier world holding one robot (as a multibody,
//! reduced coordinates) and a ground plane, gravity -9.81 m/s^2 along z, stepped at the
//! task's physics rate ([`SimConfig::physics_dt`], 200 Hz by default).
//!
//! The world knows nothing of tasks: it is bound to a list of joint names (the order of
//! every joint vector it reads or writes) and a list of points on links (whose world
//! positions it reports). Actuated joints are driven by implicit PD drives
//! ([`SimWorld::set_joint_drive`]: rapier's joint motors). Efforts set directly
//! ([`SimWorld::set_joint_efforts`]) are applied as equal and opposite wrenches on the
//! two bodies of the joint, so they act on that joint's degree of freedom alone:
//! - revolute: torque `+tau * axis` on the child body, `-tau * axis` on the parent;
//! - prismatic: force `+f * axis` on the child, `-f * axis` on the parent, both at the
//!   joint anchor, so the pair has no moment.
//!
//! The multibody maps these body wrenches to generalized forces through its Jacobians
//! (J^T w), which for such a pair is exactly `tau` on the joint's coordinate.
//!
//! A legged robot binds more ([`WorldBinding`]): a **floating base** (its root link turns
//! dynamic, so the multibody gains 6 free coordinates: the base position and orientation,
//! with the base's linear and angular velocity in the world frame as generalized velocity
//! 0..6), and **contact links**, whose normal contact force against the ground (N) the world
//! reports as the sum of the normal impulses of the last physics step divided by its length.
//! Domain randomization acts here too: friction of every collider, mass added to the base,
//! velocity pushes on the base.

use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, JointAxis, MassProperties, MotorModel, MultibodyJointHandle, PhysicsWorld, Pose,
    RigidBodyBuilder, RigidBodyHandle, RigidBodyType, Rotation, Vector,
};
use rapier3d_urdf::UrdfMultibodyOptions;

use crate::error::UrdfError;
use crate::sim::actuator::PdActuator;
use crate::urdf::{JointKind, RobotModel};

/// rapier's joint axes in the order of its 6-vector of joint coordinates.
const JOINT_AXES: [JointAxis; 6] =
    [JointAxis::LinX, JointAxis::LinY, JointAxis::LinZ, JointAxis::AngX, JointAxis::AngY, JointAxis::AngZ];

/// Physics settings of one environment.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Physics step (default: 1/200 s).
    pub physics_dt: f32,
    /// Gravity (default: `[0, 0, -9.81]` m/s^2).
    pub gravity: [f32; 3],
    /// Half extents of the ground cuboid, whose top face is the plane z = 0
    /// (default: `[100, 100, 0.05]` m: a legged robot walking at 2 m/s stays on it for a
    /// 20 s episode from any start near the origin).
    pub ground_half_extents: [f32; 3],
    /// Rapier's constraint solver (default: rapier's own settings).
    pub solver: Solver,
}

/// Rapier's constraint solver settings for one physics step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solver {
    /// Solver iterations (rapier's `num_solver_iterations`, default 4). Rapier's solver (TGS
    /// soft) integrates a substep of dt / iterations at each, and rebuilds a multibody's
    /// mass matrix (and its LU) there: the main cost of a legged robot's step.
    pub iterations: usize,
    /// Projected Gauss-Seidel sweeps over the constraints per iteration (rapier's
    /// `num_internal_pgs_iterations`, default 1): cheap, no mass-matrix rebuild; what keeps
    /// feet from slipping when the step is coarse.
    pub pgs_iterations: usize,
    /// Friction is also solved in the pass that corrects penetration (rapier's
    /// `friction_in_bias_pass`, default false).
    pub friction_in_bias_pass: bool,
}

impl Default for Solver {
    fn default() -> Self {
        Self { iterations: 4, pgs_iterations: 1, friction_in_bias_pass: false }
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            physics_dt: 1.0 / 200.0,
            gravity: [0.0, 0.0, -9.81],
            ground_half_extents: [100.0, 100.0, 0.05],
            solver: Solver::default(),
        }
    }
}

/// The pose and velocity of a floating base, in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseState {
    /// Position of the base link's origin (m).
    pub position: [f32; 3],
    /// Orientation as a unit quaternion `[x, y, z, w]` (base frame to world frame).
    pub rotation: [f32; 4],
    /// Linear velocity of the base's centre of mass (m/s, world frame; rapier's free-root
    /// velocity).
    pub linear_velocity: [f32; 3],
    /// Angular velocity (rad/s, world frame).
    pub angular_velocity: [f32; 3],
}

impl Default for BaseState {
    /// At the origin, upright, at rest.
    fn default() -> Self {
        Self {
            position: [0.0; 3],
            rotation: [0.0, 0.0, 0.0, 1.0],
            linear_velocity: [0.0; 3],
            angular_velocity: [0.0; 3],
        }
    }
}

impl BaseState {
    /// `v` (world frame) expressed in the base frame: R^T v.
    pub(crate) fn to_base_frame(self, v: [f32; 3]) -> [f32; 3] {
        let [x, y, z, w] = self.rotation;
        // Rotating by the conjugate quaternion (-x, -y, -z, w).
        rotate([-x, -y, -z, w], v)
    }

    /// `v` (base frame) expressed in the world frame: R v.
    #[cfg(test)]
    pub(crate) fn to_world_frame(self, v: [f32; 3]) -> [f32; 3] {
        rotate(self.rotation, v)
    }
}

/// Rotates `v` by the unit quaternion `q = [x, y, z, w]`: v' = v + 2 w (u x v) + 2 u x (u x v).
pub(crate) fn rotate(q: [f32; 4], v: [f32; 3]) -> [f32; 3] {
    let u = [q[0], q[1], q[2]];
    let w = q[3];
    let cross =
        |a: [f32; 3], b: [f32; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let t = cross(u, v).map(|c| 2.0 * c);
    let ut = cross(u, t);
    [v[0] + w * t[0] + ut[0], v[1] + w * t[1] + ut[1], v[2] + w * t[2] + ut[2]]
}

/// What of the robot a world binds to, besides physics settings.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct WorldBinding<'a> {
    /// Movable joints, in the order of every joint vector.
    pub(crate) joints: &'a [String],
    /// Points on links whose world positions the world reports.
    pub(crate) points: &'a [TrackedPoint],
    /// The root link, if it floats (a legged robot); `None` keeps the root fixed to the world.
    pub(crate) floating_base: Option<&'a str>,
    /// Links whose ground-contact force the world reports, in the order of
    /// [`SimWorld::contact_forces`].
    pub(crate) contact_links: &'a [String],
}

/// The floating base: its body, the multibody it roots, and its mass as loaded.
#[derive(Debug, Clone, Copy)]
struct FloatingBase {
    body: RigidBodyHandle,
    /// Any joint of the multibody (the handle by which rapier finds it).
    multibody: MultibodyJointHandle,
    mass: MassProperties,
}

/// A point fixed on a link whose world position the world reports.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackedPoint {
    /// URDF link name.
    pub(crate) link: String,
    /// Position in the link frame (m).
    pub(crate) local: [f32; 3],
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

/// A pose: position (m) and unit quaternion (x, y, z, w), in the world or in a link's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkPose {
    /// Position (m).
    pub position: [f32; 3],
    /// Rotation, unit quaternion (x, y, z, w).
    pub rotation: [f32; 4],
}

impl LinkPose {
    fn of(pose: &Pose) -> Self {
        let r = pose.rotation;
        Self { position: pose.translation.to_array(), rotation: [r.x, r.y, r.z, r.w] }
    }
}

/// A collision shape of a link, placed in the link's frame, as a viewer draws it: boxes,
/// spheres and cylinders (a capsule is a cylinder with a sphere at each end; any other shape
/// its bounding box).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkShape {
    /// A box.
    Box {
        /// Its centre and orientation in the link's frame.
        pose: LinkPose,
        /// Side lengths (m).
        size: [f32; 3],
    },
    /// A sphere.
    Sphere {
        /// Its centre in the link's frame.
        pose: LinkPose,
        /// Radius (m).
        radius: f32,
    },
    /// A cylinder along its pose's z axis.
    Cylinder {
        /// Its centre and orientation in the link's frame.
        pose: LinkPose,
        /// Radius (m).
        radius: f32,
        /// Length along the axis (m).
        length: f32,
    },
}

/// The physics of one environment.
pub struct SimWorld {
    physics: PhysicsWorld,
    joints: Vec<BoundJoint>,
    points: Vec<(RigidBodyHandle, Vector)>,
    ground: ColliderHandle,
    base: Option<FloatingBase>,
    /// Colliders of each contact link.
    contact_links: Vec<Vec<ColliderHandle>>,
    /// Every collider of the robot.
    robot_colliders: Vec<ColliderHandle>,
    /// Every body of the robot.
    robot_bodies: Vec<RigidBodyHandle>,
}

impl SimWorld {
    /// Builds a world holding `model` above a ground plane, bound to the movable joints
    /// `joint_names` (in that order) and to the points `points`, with the root fixed.
    pub fn new(
        model: &RobotModel,
        joint_names: &[String],
        points: &[TrackedPoint],
        config: &SimConfig,
    ) -> Result<Self, UrdfError> {
        Self::bind(model, &WorldBinding { joints: joint_names, points, ..WorldBinding::default() }, config)
    }

    /// Builds a world holding `model` above a ground plane, bound as `binding` says.
    pub(crate) fn bind(model: &RobotModel, binding: &WorldBinding<'_>, config: &SimConfig) -> Result<Self, UrdfError> {
        let (joint_names, points) = (binding.joints, binding.points);
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::from_array(config.gravity);
        physics.integration_parameters.dt = config.physics_dt;
        let solver = config.solver;
        physics.integration_parameters.num_solver_iterations = solver.iterations.max(1);
        physics.integration_parameters.num_internal_pgs_iterations = solver.pgs_iterations.max(1);
        physics.integration_parameters.friction_in_bias_pass = solver.friction_in_bias_pass;

        let [hx, hy, hz] = config.ground_half_extents;
        let ground_body = physics.bodies.insert(RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -hz)));
        let ground = physics.colliders.insert_with_parent(
            ColliderBuilder::cuboid(hx, hy, hz).build(),
            ground_body,
            &mut physics.bodies,
        );

        let handles = model.rapier.clone().insert_using_multibody_joints(
            &mut physics.bodies,
            &mut physics.colliders,
            &mut physics.multibody_joints,
            UrdfMultibodyOptions::DISABLE_SELF_CONTACTS,
        );

        // The URDF loads with a fixed root; a floating base is made dynamic here, before the
        // first forward kinematics gives its multibody the 6 free root coordinates.
        let base_body = match binding.floating_base {
            Some(link) => {
                let body = handles.links[model.body_index(link)?].body;
                if let Some(rb) = physics.bodies.get_mut(body) {
                    rb.set_body_type(RigidBodyType::Dynamic, true);
                }
                Some(body)
            }
            None => None,
        };
        // A multibody learns whether its root is fixed (and drops or adds the root's 6 free
        // coordinates, which renumbers the others) at its first forward kinematics: do it now.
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

        let base = match (base_body, binding.floating_base) {
            (Some(body), Some(link)) => {
                let joint = handles.joints.iter().find_map(|j| j.joint);
                let multibody = joint.filter(|&h| {
                    physics.multibody_joints.get(h).is_some_and(|(mb, _)| mb.root().rigid_body_handle() == body)
                });
                let Some(multibody) = multibody else {
                    let root = handles.joints.iter().find_map(|j| j.joint).and_then(|h| {
                        let (mb, _) = physics.multibody_joints.get(h)?;
                        let root = mb.root().rigid_body_handle();
                        let index = handles.links.iter().position(|l| l.body == root)?;
                        model.body_links.get(index).cloned()
                    });
                    return Err(UrdfError::BaseNotRoot {
                        origin: model.origin.clone(),
                        link: link.to_string(),
                        root: root.unwrap_or_default(),
                    });
                };
                // rapier computes a body's mass (the URDF inertial, as additional mass) at the first
                // step; the base's is needed now, as the reference for added mass.
                let colliders = &physics.colliders;
                let mass = physics
                    .bodies
                    .get_mut(body)
                    .map(|rb| {
                        rb.recompute_mass_properties_from_colliders(colliders);
                        rb.mass_properties().local_mprops
                    })
                    .unwrap_or_default();
                Some(FloatingBase { body, multibody, mass })
            }
            _ => None,
        };
        let mut contact_links = Vec::with_capacity(binding.contact_links.len());
        for link in binding.contact_links {
            let index = model.body_index(link)?;
            contact_links.push(handles.links[index].colliders.iter().map(|c| c.handle).collect());
        }
        let robot_colliders = handles.links.iter().flat_map(|l| l.colliders.iter().map(|c| c.handle)).collect();
        let robot_bodies = handles.links.iter().map(|l| l.body).collect();
        Ok(Self { physics, joints, points: bound_points, ground, base, contact_links, robot_colliders, robot_bodies })
    }

    /// Physics step (s).
    #[cfg(test)]
    pub(crate) fn dt(&self) -> f32 {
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

    /// Sets the armature (reflected rotor inertia, kg m^2 or kg) of each bound joint: inertia
    /// added to the joint's own diagonal of the multibody mass matrix, as a geared motor's
    /// rotor adds it to the joint it drives (rapier's multibody armature; MuJoCo's
    /// `armature`). Default: 0 (the URDF has no such element).
    ///
    /// Shape: `armature`: `[num_joints]`.
    pub fn set_joint_armature(&mut self, armature: &[f32]) {
        for (joint, &a) in self.joints.iter().zip(armature) {
            let Some((multibody, link_id)) = self.physics.multibody_joints.get_mut(joint.handle) else {
                continue;
            };
            let Some(assembly_id) = multibody.link(link_id).map(|l| l.assembly_id()) else {
                continue;
            };
            multibody.armature_mut()[assembly_id] = a;
        }
    }

    /// Drives bound joint `j` towards `target` (rad or m) with `pd` until changed: rapier's
    /// force-based joint motor, a spring-damper (stiffness Kp, damping Kd) solved implicitly
    /// with the joint's other constraints, its effort bounded by `pd.effort` inside the
    /// solver. Its torque is `pd.effort(target, q, qdot)` at the state the step ends in
    /// (backward Euler), which is what [`crate::sim::PdActuator::effort`] reports after the
    /// step. With `pd.wrap_error` the target is moved by whole turns to the one nearest the
    /// joint's current angle (a continuous joint's motor would otherwise unwind it).
    pub(crate) fn set_joint_drive(&mut self, j: usize, target: f32, pd: &PdActuator) {
        let Some(joint) = self.joints.get(j) else { return };
        let Some((multibody, link_id)) = self.physics.multibody_joints.get_mut(joint.handle) else {
            return;
        };
        let Some(link) = multibody.link_mut(link_id) else { return };
        let target = if pd.wrap_error {
            let q = link.joint.coords()[joint.coord];
            q + crate::sim::wrap_angle(target - q)
        } else {
            target
        };
        let axis = JOINT_AXES[joint.coord];
        link.joint
            .data
            .set_motor(axis, target, 0.0, pd.kp, pd.kd)
            .set_motor_max_force(axis, pd.effort)
            .set_motor_model(axis, MotorModel::ForceBased);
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

    /// The floating base's pose and velocity (`None` for a fixed root).
    pub(crate) fn base_state(&self) -> Option<BaseState> {
        let base = self.base?;
        let rb = self.physics.bodies.get(base.body)?;
        let (multibody, _) = self.physics.multibody_joints.get(base.multibody)?;
        let v = multibody.generalized_velocity();
        let pose = rb.position();
        let r = pose.rotation;
        Some(BaseState {
            position: pose.translation.to_array(),
            rotation: [r.x, r.y, r.z, r.w],
            linear_velocity: [v[0], v[1], v[2]],
            angular_velocity: [v[3], v[4], v[5]],
        })
    }

    /// Teleports the floating base to `state` (joint coordinates unchanged); no effect on a
    /// fixed root.
    pub(crate) fn set_base_state(&mut self, state: &BaseState) {
        let Some(base) = self.base else { return };
        let physics = &mut self.physics;
        let [x, y, z, w] = state.rotation;
        let pose = Pose::from_parts(Vector::from_array(state.position), Rotation::from_xyzw(x, y, z, w).normalize());
        if let Some(rb) = physics.bodies.get_mut(base.body) {
            rb.set_position(pose, true);
        }
        if let Some((multibody, _)) = physics.multibody_joints.get_mut(base.multibody) {
            let mut v = multibody.generalized_velocity_mut();
            for i in 0..3 {
                v[i] = state.linear_velocity[i];
                v[3 + i] = state.angular_velocity[i];
            }
            multibody.forward_kinematics(&physics.bodies, true);
            multibody.update_rigid_bodies(&mut physics.bodies, true);
        }
    }

    /// Adds `dv` (m/s, world frame) to the floating base's linear velocity (a push).
    pub(crate) fn push_base(&mut self, dv: [f32; 3]) {
        let Some(base) = self.base else { return };
        if let Some((multibody, _)) = self.physics.multibody_joints.get_mut(base.multibody) {
            let mut v = multibody.generalized_velocity_mut();
            for (i, d) in dv.iter().enumerate() {
                v[i] += d;
            }
        }
    }

    /// Lifts (or lowers) the floating base so that the lowest point of the robot's colliders
    /// is `clearance` (m) above the ground plane z = 0.
    pub(crate) fn place_above_ground(&mut self, clearance: f32) {
        let Some(mut state) = self.base_state() else { return };
        let colliders = &self.physics.colliders;
        let bodies = &self.physics.bodies;
        let lowest = self
            .robot_colliders
            .iter()
            .filter_map(|&h| {
                let co = colliders.get(h)?;
                let rb = bodies.get(co.parent()?)?;
                let pose = *rb.position() * co.position_wrt_parent().copied().unwrap_or(Pose::IDENTITY);
                Some(co.shape().compute_aabb(&pose).mins.z)
            })
            .fold(f32::INFINITY, f32::min);
        if lowest.is_finite() {
            state.position[2] += clearance - lowest;
            self.set_base_state(&state);
        }
    }

    /// Normal contact force (N) between each contact link and the ground during the last
    /// physics step. Shape: `out`: `[num_contact_links]`.
    pub(crate) fn contact_forces(&self, out: &mut [f32]) {
        let narrow = &self.physics.narrow_phase;
        let dt = self.physics.integration_parameters.dt;
        for (slot, colliders) in out.iter_mut().zip(&self.contact_links) {
            let impulse: f32 = colliders
                .iter()
                .filter_map(|&c| narrow.contact_pair(self.ground, c))
                .map(|pair| pair.total_impulse_magnitude())
                .sum();
            *slot = impulse / dt;
        }
    }

    /// Sets the friction coefficient of every robot collider and of the ground (so that
    /// rapier's default averaging rule gives `friction` for their contacts).
    pub(crate) fn set_friction(&mut self, friction: f32) {
        for &h in self.robot_colliders.iter().chain(std::iter::once(&self.ground)) {
            if let Some(co) = self.physics.colliders.get_mut(h) {
                co.set_friction(friction);
            }
        }
    }

    /// Sets the floating base's mass to its URDF mass plus `added` (kg), scaling its
    /// inertia in proportion; no effect on a fixed root.
    pub(crate) fn set_added_base_mass(&mut self, added: f32) {
        let Some(base) = self.base else { return };
        let mut mass = base.mass;
        let loaded = mass.mass();
        mass.set_mass((loaded + added).max(0.1 * loaded), true);
        if let Some(rb) = self.physics.bodies.get_mut(base.body) {
            rb.set_additional_mass_properties(mass, true);
        }
    }

    /// Total mass of the robot's bodies (kg).
    pub(crate) fn robot_mass(&self) -> f32 {
        self.robot_bodies
            .iter()
            .filter_map(|&h| self.physics.bodies.get(h))
            .map(|rb| rb.mass_properties().local_mprops.mass())
            .sum()
    }

    /// Advances the physics by one step ([`SimConfig::physics_dt`]).
    pub fn step(&mut self) {
        self.physics.step();
    }

    /// World velocities (m/s) of the tracked points (the velocity of the link's material
    /// point there).
    ///
    /// Shape: `out`: `[num_points]`.
    pub(crate) fn point_velocities(&self, out: &mut [[f32; 3]]) {
        for (slot, (body, local)) in out.iter_mut().zip(&self.points) {
            if let Some(rb) = self.physics.bodies.get(*body) {
                *slot = rb.velocity_at_point(rb.position().transform_point(*local)).to_array();
            }
        }
    }

    /// World pose of every link of the robot, in the order of [`RobotModel`]'s body links.
    pub(crate) fn link_poses(&self, out: &mut Vec<LinkPose>) {
        out.clear();
        let identity = LinkPose { position: [0.0; 3], rotation: [0.0, 0.0, 0.0, 1.0] };
        out.extend(
            self.robot_bodies
                .iter()
                .map(|&h| self.physics.bodies.get(h).map_or(identity, |rb| LinkPose::of(rb.position()))),
        );
    }

    /// The collision shapes of every link (in the order of [`RobotModel`]'s body links),
    /// each in its link's frame.
    pub(crate) fn link_shapes(&self) -> Vec<Vec<LinkShape>> {
        let mut shapes = vec![Vec::new(); self.robot_bodies.len()];
        for &h in &self.robot_colliders {
            let Some(co) = self.physics.colliders.get(h) else { continue };
            let Some(link) = co.parent().and_then(|p| self.robot_bodies.iter().position(|&b| b == p)) else { continue };
            let local = co.position_wrt_parent().copied().unwrap_or(Pose::IDENTITY);
            let shape = co.shape();
            let out = &mut shapes[link];
            if let Some(c) = shape.as_cuboid() {
                out.push(LinkShape::Box { pose: LinkPose::of(&local), size: (2.0 * c.half_extents).to_array() });
            } else if let Some(b) = shape.as_ball() {
                out.push(LinkShape::Sphere { pose: LinkPose::of(&local), radius: b.radius });
            } else if let Some(c) = shape.as_cylinder() {
                // parry's cylinders lie along y; a viewer's along z: turn z onto y.
                let turn = Pose::from_parts(Vector::ZERO, Rotation::from_rotation_x(-std::f32::consts::FRAC_PI_2));
                let pose = LinkPose::of(&(local * turn));
                out.push(LinkShape::Cylinder { pose, radius: c.radius, length: 2.0 * c.half_height });
            } else if let Some(c) = shape.as_capsule() {
                let (a, b) = (local.transform_point(c.segment.a), local.transform_point(c.segment.b));
                let axis = b - a;
                let length = axis.length();
                let rotation = if length > 1e-9 {
                    Rotation::from_rotation_arc(Vector::Z, axis / length)
                } else {
                    Rotation::IDENTITY
                };
                let centre = Pose::from_parts((a + b) * 0.5, rotation);
                out.push(LinkShape::Cylinder { pose: LinkPose::of(&centre), radius: c.radius, length });
                for end in [a, b] {
                    let pose = LinkPose { position: end.to_array(), rotation: [0.0, 0.0, 0.0, 1.0] };
                    out.push(LinkShape::Sphere { pose, radius: c.radius });
                }
            } else {
                let aabb = shape.compute_aabb(&local);
                let centre = LinkPose { position: aabb.center().to_array(), rotation: [0.0, 0.0, 0.0, 1.0] };
                out.push(LinkShape::Box { pose: centre, size: aabb.extents().to_array() });
            }
        }
        shapes
    }

    /// World positions (m) of the tracked points.
    ///
    /// Shape: `out`: `[num_points]`.
    pub(crate) fn point_positions(&self, out: &mut [[f32; 3]]) {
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

    /// Runs `steps` physics steps under the implicit PD drive; returns the last (q, qdot,
    /// applied effort).
    fn hold(world: &mut SimWorld, pd: &PdActuator, target: f32, steps: usize) -> (f32, f32, f32) {
        let (mut q, mut qd) = ([0.0], [0.0]);
        world.set_joint_drive(0, target, pd);
        for _ in 0..steps {
            world.step();
        }
        world.joint_state(&mut q, &mut qd);
        (q[0], qd[0], pd.effort(target, q[0], qd[0]))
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
        w.set_joint_drive(0, 1.5, &pd);
        for _ in 0..1000 {
            w.step();
            w.joint_state(&mut q, &mut qd);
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

    #[test]
    fn base_frame_rotation_is_the_inverse_of_the_base_rotation() {
        // 90 degrees about z: world +x is base -y.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let base = BaseState { rotation: [0.0, 0.0, h, h], ..BaseState::default() };
        let v = base.to_base_frame([1.0, 0.0, 0.0]);
        assert!((v[0]).abs() < 1e-6 && (v[1] + 1.0).abs() < 1e-6 && v[2].abs() < 1e-6, "{v:?}");
        let w = base.to_world_frame(v);
        assert!((w[0] - 1.0).abs() < 1e-6 && w[1].abs() < 1e-6, "{w:?}");
    }
}

//! The quadruped's body: its geometry, mass, joints and actuators, and its construction as
//! one rapier multibody (reduced coordinates) standing on a ground plane.
//!
//! The body is the gym "ant" (`ant.xml` of T-MCL), built in code rather than loaded from
//! MJCF: it is thirteen primitive shapes and eight hinges, every number of the model is a
//! named constant here, and the pieces the environment needs (which rigid body is which
//! link, the hinge axes for the actuators, collision groups so that the robot touches only
//! the ground, as MuJoCo's `conaffinity="0"` does) are set directly instead of being
//! recovered from a loader's handles.
//!
//! ## Frames
//! World: `z` up, gravity `-9.81 m/s²` along `z`, the ground is the plane `z = 0`. The
//! torso frame's origin is the centre of the torso sphere; at zero joint angles (the MJCF
//! rest pose) the legs lie in the torso's `xy` plane along the diagonals: leg `k` points
//! along `(sx, sy, 0)/√2` with the signs of [`Leg::direction`]. Each thigh and shin frame has
//! its origin at its proximal joint and the torso's orientation at zero joint angles.
//!
//! ## Mass
//! Every shape has density [`DENSITY_KG_PER_M3`]; rapier (parry) computes a capsule's
//! inertia exactly as a cylinder plus two offset hemispheres, the formula MuJoCo's
//! `inertiafromgeom` uses. The torso (sphere and the four fixed "aux" capsules) weighs
//! 0.484 kg, each thigh 0.039 kg, each shin 0.068 kg: 0.91 kg in all.

use rapier3d::prelude::*;

use super::Leg;

/// Radius of the torso sphere (MJCF `torso_geom`).
pub const TORSO_RADIUS_M: f32 = 0.25;
/// Radius of every leg capsule.
pub const LIMB_RADIUS_M: f32 = 0.08;
/// Length of the segment of an aux (torso-fixed) capsule and of a thigh capsule, along the
/// leg's diagonal: `|(0.2, 0.2)|`.
pub const UPPER_SEGMENT_M: f32 = 0.282_842_7;
/// Length of the segment of a shin ("ankle") capsule: `|(0.4, 0.4)|`.
pub const SHIN_SEGMENT_M: f32 = 0.565_685_4;
/// Density of every shape.
pub const DENSITY_KG_PER_M3: f32 = 5.0;
/// Coulomb friction coefficient of every shape and of the ground.
pub const FRICTION: f32 = 1.0;
/// Viscous damping of each hinge (generalised force `-d·q̇`), MJCF `damping="1"`.
pub const JOINT_DAMPING_NMS_PER_RAD: f32 = 1.0;
/// Armature of each hinge: rotor inertia added to the hinge's diagonal entry of the
/// joint-space mass matrix, MJCF `armature="1"`.
pub const JOINT_ARMATURE_KG_M2: f32 = 1.0;
/// Motor gear: a command `u ∈ [-1, 1]` applies the hinge torque `u · GEAR_NM`.
pub const GEAR_NM: f32 = 150.0;
/// Range of every hip hinge, `±30°`.
pub const HIP_RANGE_RAD: [f32; 2] = [-std::f32::consts::FRAC_PI_6, std::f32::consts::FRAC_PI_6];
/// Gravity along the world `z` axis.
pub const GRAVITY_M_PER_S2: f32 = -9.81;

/// Number of rigid bodies: the torso, four thighs and four shins.
pub const N_BODIES: usize = 9;
/// Number of collision shapes: the torso sphere, four aux capsules fixed to the torso, four
/// thigh capsules and four shin capsules.
pub const N_GEOMS: usize = 13;

/// Which link of the robot a rigid body or shape belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Link {
    /// The torso (the free-floating base).
    Torso,
    /// The thigh of a leg, between the hip and the ankle hinge (MJCF `aux_k` body).
    Thigh(Leg),
    /// The shin of a leg, distal to the ankle hinge.
    Shin(Leg),
}

impl Link {
    /// The nine links in body order: torso, then per leg (in [`Leg::ALL`](crate::ant::Leg::ALL) order) the thigh and
    /// the shin.
    pub const ALL: [Link; N_BODIES] = [
        Link::Torso,
        Link::Thigh(Leg::FrontLeft),
        Link::Shin(Leg::FrontLeft),
        Link::Thigh(Leg::FrontRight),
        Link::Shin(Leg::FrontRight),
        Link::Thigh(Leg::BackLeft),
        Link::Shin(Leg::BackLeft),
        Link::Thigh(Leg::BackRight),
        Link::Shin(Leg::BackRight),
    ];

    /// The link's position in [`Link::ALL`].
    pub fn index(self) -> usize {
        match self {
            Link::Torso => 0,
            Link::Thigh(leg) => 1 + 2 * leg.index(),
            Link::Shin(leg) => 2 + 2 * leg.index(),
        }
    }

    /// The leg the link belongs to (`None` for the torso).
    pub fn leg(self) -> Option<Leg> {
        match self {
            Link::Torso => None,
            Link::Thigh(leg) | Link::Shin(leg) => Some(leg),
        }
    }
}

/// The shape of one collision geometry, in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GeomShape {
    /// A sphere centred on the frame's origin.
    Sphere {
        /// Radius.
        radius_m: f32,
    },
    /// A capsule whose segment runs along the frame's `z` axis from `-half_length_m` to
    /// `+half_length_m`, with hemispherical caps of `radius_m` at both ends.
    Capsule {
        /// Radius of the cylinder and of the caps.
        radius_m: f32,
        /// Half the length of the segment (the capsule's total length is
        /// `2 (half_length_m + radius_m)`).
        half_length_m: f32,
    },
}

/// One collision geometry of the robot and where it is in the world, for 3D logging.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geom {
    /// The link (rigid body) the shape is fixed to.
    pub link: Link,
    /// A name for display: `torso`, `aux_0`, `thigh_0`, `shin_0`, … (by [`Leg::index`]).
    pub name: &'static str,
    /// The shape in its own frame.
    pub shape: GeomShape,
    /// World position of the shape's centre.
    pub position_m: [f32; 3],
    /// World orientation of the shape's frame as a unit quaternion `[x, y, z, w]` (for a
    /// capsule, its local `z` axis is the capsule's axis).
    pub rotation_xyzw: [f32; 4],
}

/// The world pose of one rigid body, for 3D logging.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyPose {
    /// Which link.
    pub link: Link,
    /// World position of the link frame's origin (for a thigh or shin, its proximal joint).
    pub position_m: [f32; 3],
    /// World orientation of the link frame as a unit quaternion `[x, y, z, w]`.
    pub rotation_xyzw: [f32; 4],
    /// World position of the link's centre of mass.
    pub center_of_mass_m: [f32; 3],
}

/// A motor that applies a torque about one hinge of a multibody: `+τ·a` on the child link
/// and `-τ·a` on the parent, with `a` the hinge axis in the world.
///
/// On a reduced-coordinate multibody this pair is exactly the generalised force `τ` on the
/// hinge's coordinate and nothing on any other: the child's angular Jacobian column of the
/// hinge is `a`, the parent does not move with the hinge, and for every coordinate above
/// the hinge the two torques cancel. MuJoCo's `<motor>` is the same generalised force. The
/// torque is an external force of the step (rapier keeps user forces until they are reset),
/// so [`HingeActuator::apply`] is called before every physics step: the axis turns with the
/// parent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HingeActuator {
    /// The parent link's rigid body.
    pub parent: RigidBodyHandle,
    /// The child link's rigid body.
    pub child: RigidBodyHandle,
    /// The hinge axis (unit) in the parent's frame.
    pub axis_in_parent: Vector,
}

impl HingeActuator {
    /// Replace the torques on both bodies by `±torque_nm` about the hinge axis at its
    /// current world orientation. (Each body of a chain is the child of one hinge and the
    /// parent of others: use [`apply_hinge_torques`] to set all of a chain's torques.)
    pub fn apply(&self, bodies: &mut RigidBodySet, torque_nm: f32) {
        bodies[self.parent].reset_torques(false);
        bodies[self.child].reset_torques(false);
        self.add(bodies, torque_nm);
    }

    /// Add `±torque_nm` about the hinge axis to the torques already on the two bodies.
    pub fn add(&self, bodies: &mut RigidBodySet, torque_nm: f32) {
        let axis_world = *bodies[self.parent].rotation() * self.axis_in_parent;
        let tau = axis_world * torque_nm;
        bodies[self.child].add_torque(tau, true);
        bodies[self.parent].add_torque(-tau, true);
    }
}

/// Set the torques of every body of a chain: clear them on all `bodies_of_chain`, then add
/// `torques_nm[i]` about `actuators[i]`.
///
/// # Panics
/// If `actuators` and `torques_nm` differ in length.
pub fn apply_hinge_torques(
    bodies: &mut RigidBodySet,
    bodies_of_chain: &[RigidBodyHandle],
    actuators: &[HingeActuator],
    torques_nm: &[f32],
) {
    assert_eq!(actuators.len(), torques_nm.len(), "one torque per actuator");
    for &h in bodies_of_chain {
        bodies[h].reset_torques(false);
    }
    for (a, &t) in actuators.iter().zip(torques_nm) {
        a.add(bodies, t);
    }
}

/// The built robot: its physics world and which handle is which.
pub(crate) struct Robot {
    pub world: PhysicsWorld,
    /// Rigid bodies in [`Link::ALL`] order.
    pub bodies: [RigidBodyHandle; N_BODIES],
    /// Colliders in geom order (see [`GEOM_NAMES`]).
    pub colliders: [ColliderHandle; N_GEOMS],
    /// Hinges in joint order: per leg (in [`Leg::ALL`](crate::ant::Leg::ALL) order) the hip, then the ankle.
    pub hinges: [HingeActuator; 8],
    /// The multibody joint of the last hinge (any joint identifies the multibody).
    pub joint: MultibodyJointHandle,
}

/// Names of the geoms, in collider order: the torso sphere, then per leg the aux capsule
/// (fixed to the torso), the thigh capsule and the shin capsule.
pub(crate) const GEOM_NAMES: [&str; N_GEOMS] = [
    "torso", "aux_0", "thigh_0", "shin_0", "aux_1", "thigh_1", "shin_1", "aux_2", "thigh_2",
    "shin_2", "aux_3", "thigh_3", "shin_3",
];

/// The link each geom (in collider order) is fixed to.
pub(crate) fn geom_link(i: usize) -> Link {
    match i {
        0 => Link::Torso,
        _ => {
            let leg = Leg::ALL[(i - 1) / 3];
            match (i - 1) % 3 {
                0 => Link::Torso,
                1 => Link::Thigh(leg),
                _ => Link::Shin(leg),
            }
        }
    }
}

/// Collision groups: the robot's shapes touch the ground and nothing of the robot itself
/// (MuJoCo: `contype=1 conaffinity=0` on the robot, `conaffinity=1` on the floor).
const ROBOT_GROUP: Group = Group::GROUP_1;
const GROUND_GROUP: Group = Group::GROUP_2;

fn limb_collider(from: Vector, to: Vector) -> ColliderBuilder {
    ColliderBuilder::capsule_from_endpoints(from, to, LIMB_RADIUS_M)
        .density(DENSITY_KG_PER_M3)
        .friction(FRICTION)
        .collision_groups(InteractionGroups::new(
            ROBOT_GROUP,
            GROUND_GROUP,
            InteractionTestMode::And,
        ))
}

/// A hinge about `axis_in_parent` at `anchor_in_parent` (the child frame's origin), with the
/// child frame aligned with the parent's at zero angle, limited to `range_rad`. The joint
/// frames map their `x` axis (rapier's hinge axis) to `axis_in_parent`, so the joint angle is
/// the right-handed rotation about that axis, MuJoCo's sign.
fn hinge(anchor_in_parent: Vector, axis_in_parent: Vector, range_rad: [f32; 2]) -> GenericJoint {
    let frame_rot = Rotation::from_rotation_arc(Vector::X, axis_in_parent);
    GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
        .local_frame1(Pose::from_parts(anchor_in_parent, frame_rot))
        .local_frame2(Pose::from_parts(Vector::ZERO, frame_rot))
        .limits(JointAxis::AngX, range_rad)
        .contacts_enabled(false)
        .build()
}

/// Build the robot in its MJCF rest pose (torso at `torso_position_m`, upright, every joint
/// angle zero, at rest) on the ground plane, with physics step `dt_s`.
pub(crate) fn build(torso_position_m: Vector, dt_s: f32) -> Robot {
    let mut world = PhysicsWorld::new();
    world.gravity = Vector::new(0.0, 0.0, GRAVITY_M_PER_S2);
    world.integration_parameters.dt = dt_s;

    let ground = world.insert_body(RigidBodyBuilder::fixed());
    world.insert_collider(
        ColliderBuilder::halfspace(rapier3d::na::Unit::new_unchecked(Vector::Z))
            .friction(FRICTION)
            .collision_groups(InteractionGroups::new(
                GROUND_GROUP,
                ROBOT_GROUP,
                InteractionTestMode::And,
            )),
        Some(ground),
    );

    // Sleeping would freeze a resting robot and change its dynamics; the robot never sleeps.
    let dynamic = |p: Vector| RigidBodyBuilder::dynamic().translation(p).can_sleep(false);
    let torso = world.insert_body(dynamic(torso_position_m));
    let mut colliders = Vec::with_capacity(N_GEOMS);
    colliders.push(
        world.insert_collider(
            ColliderBuilder::ball(TORSO_RADIUS_M)
                .density(DENSITY_KG_PER_M3)
                .friction(FRICTION)
                .collision_groups(InteractionGroups::new(
                    ROBOT_GROUP,
                    GROUND_GROUP,
                    InteractionTestMode::And,
                )),
            Some(torso),
        ),
    );

    let mut bodies = vec![torso];
    let mut hinges = Vec::with_capacity(8);
    let mut joint = None;
    for leg in Leg::ALL {
        let [sx, sy] = leg.direction();
        // One diagonal step of 0.2 m along x and y.
        let step = Vector::new(0.2 * sx, 0.2 * sy, 0.0);
        colliders.push(world.insert_collider(limb_collider(Vector::ZERO, step), Some(torso)));

        let thigh = world.insert_body(dynamic(torso_position_m + step));
        colliders.push(world.insert_collider(limb_collider(Vector::ZERO, step), Some(thigh)));
        let hip = hinge(step, Vector::Z, HIP_RANGE_RAD);
        world
            .multibody_joints
            .insert(torso, thigh, hip, true)
            .expect("the legs form a tree");
        hinges.push(HingeActuator {
            parent: torso,
            child: thigh,
            axis_in_parent: Vector::Z,
        });

        let shin = world.insert_body(dynamic(torso_position_m + 2.0 * step));
        colliders.push(world.insert_collider(limb_collider(Vector::ZERO, 2.0 * step), Some(shin)));
        let axis = leg.ankle_axis();
        let ankle = hinge(step, axis, leg.ankle_range_rad());
        joint = world.multibody_joints.insert(thigh, shin, ankle, true);
        hinges.push(HingeActuator {
            parent: thigh,
            child: shin,
            axis_in_parent: axis,
        });
        bodies.extend([thigh, shin]);
    }
    let joint = joint.expect("the ant has joints");

    let (mb, _) = world
        .multibody_joints
        .get_mut(joint)
        .expect("the joint just inserted");
    mb.set_self_contacts_enabled(false);
    // Root (free joint) first, then the hinges in insertion order: per leg the hip, the
    // ankle. The root has no damping nor armature (MJCF `root`: armature 0, damping 0);
    // rapier's default angular damping of 0.1 on the free joint is removed.
    let ndofs = mb.ndofs();
    assert_eq!(ndofs, 14, "6 free-joint DoFs and 8 hinges");
    for i in 0..ndofs {
        let (d, a) = if i < 6 {
            (0.0, 0.0)
        } else {
            (JOINT_DAMPING_NMS_PER_RAD, JOINT_ARMATURE_KG_M2)
        };
        mb.damping_mut()[i] = d;
        mb.armature_mut()[i] = a;
    }

    Robot {
        world,
        bodies: bodies.try_into().expect("9 bodies"),
        colliders: colliders.try_into().expect("13 colliders"),
        hinges: hinges.try_into().expect("8 hinges"),
        joint,
    }
}

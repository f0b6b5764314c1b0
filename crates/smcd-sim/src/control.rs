//! Online adaptation during control (appendix A.4): a two-link arm with a
//! telescoping second link follows a target moving on a circle, under the resolved-rate
//! PD law `u = -K1 J†(x - x_g) - K2 q̇` with `J` the *adapter's* input Jacobian.
//!
//! One control step `k` (time `k · dt_s`):
//! 1. the arm has link lengths `l1 = first_link_m`, `l2(k) = 1 + 0.25 sin(πk/20)`; the
//!    adapter is told them through [`ArmAdapter::set_link_lengths`] (only oracles listen);
//! 2. the end effector `x_k = fk(q_k)` is measured with noise `ε ~ N(0, obs_noise_std²)`,
//!    and the adapter observes `(wrap(q_k), x_k + ε)`;
//! 3. the error `|x_k - x_g(k)|` is recorded (noise-free);
//! 4. the adapter's (updated) Jacobian `J` at `q_k` gives
//!    `u = -K1 J†(x̂ - x_g(k)) - K2 q̇_k`, where `x̂` is the measured end effector
//!    ([`Feedback::Measured`], the default) or the adapter's prediction
//!    ([`Feedback::Predicted`]);
//! 5. the joint-space double integrator `q̈ = u` advances by semi-implicit Euler:
//!    `q̇ ← q̇ + u dt`, `q ← q + q̇ dt`.
//!
//! The target is `x_g(k) = r [cos(φ + ω k dt), sin(φ + ω k dt)]`, `r ~ U(0.3, 1.5)`,
//! `φ ~ U(-π, π)`, turning counter-clockwise at `ω = target_speed_rad_s`; the arm starts at
//! `q_0 ~ U(-π, π)²` at rest.

use serde::{Deserialize, Serialize};
use smcd_core::rng::Rng;
use smcd_core::{Error, Result};

use crate::oracle::ArmAdapter;
use crate::two_link::{
    LinkLengths, OBS_NOISE_STD_M, check_nonneg, pinv2, uniform_angle, wrap_angle,
};

/// Control time step. The paper does not give one; 0.05 s with the gains below settles a
/// static target in about 2 s (the defaults are calibrated against it; docs/sweeps.md
/// sweeps this choice).
pub const DT_S: f64 = 0.05;
/// Angular speed of the target on its circle (our choice: the paper gives none).
pub const TARGET_SPEED_RAD_S: f64 = 0.5;
/// Position gain `K1` (paper).
pub const K1: f64 = 20.0;
/// Velocity gain `K2` (paper).
pub const K2: f64 = 5.0;
/// Number of control steps, `k = 0..=100` (paper: `k ∈ (0, 100)`).
pub const N_STEPS: usize = 101;

/// Which end-effector position the control law compares with the target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Feedback {
    /// The measured end effector (the adapter only supplies the Jacobian). The default:
    /// the arm observes its end effector every step anyway.
    #[default]
    Measured,
    /// The adapter's prediction at the current joint angles (a purely model-based loop, in
    /// which a wrong model also biases where the arm settles).
    Predicted,
}

impl Feedback {
    const ALL: [Feedback; 2] = [Feedback::Measured, Feedback::Predicted];

    fn as_str(self) -> &'static str {
        match self {
            Feedback::Measured => "measured",
            Feedback::Predicted => "predicted",
        }
    }
}

impl std::str::FromStr for Feedback {
    type Err = Error;
    /// `measured` or `predicted` (the names serde uses).
    fn from_str(s: &str) -> Result<Self> {
        match Feedback::ALL.into_iter().find(|f| f.as_str() == s) {
            Some(f) => Ok(f),
            None => Err(Error::InvalidArgument {
                name: "feedback",
                reason: format!("expected one of \"measured\", \"predicted\", got {s:?}"),
            }),
        }
    }
}

impl std::fmt::Display for Feedback {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Settings of the control task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlConfig {
    /// Control steps per run (`k = 0 .. n_steps`).
    pub n_steps: usize,
    /// Time step.
    pub dt_s: f64,
    /// Angular speed of the target.
    pub target_speed_rad_s: f64,
    /// Smallest target circle radius.
    pub radius_min_m: f64,
    /// Largest target circle radius.
    pub radius_max_m: f64,
    /// Position gain.
    pub k1: f64,
    /// Velocity gain.
    pub k2: f64,
    /// The first link's (fixed) length. Default 1.0, the mean of the task distribution:
    /// the paper varies only the second link, and a fixed `l1` keeps every run's arm
    /// equally hard so that the spread over repetitions comes from starts and targets.
    pub first_link_m: f64,
    /// Mean of the telescoping second link.
    pub l2_mean_m: f64,
    /// Amplitude of the telescoping second link.
    pub l2_amplitude_m: f64,
    /// Half-period (in steps) of the telescoping: `l2 = mean + amp · sin(π k / half)`.
    pub l2_half_period_steps: f64,
    /// Standard deviation of the end-effector measurement noise.
    pub obs_noise_std_m: f64,
    /// Damping `λ` of the pseudo-inverse (see [`pinv2`]); 0 = exact Moore–Penrose with
    /// numpy-style truncation of tiny singular values.
    pub pinv_damping: f64,
    /// Which position the control law uses.
    pub feedback: Feedback,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            n_steps: N_STEPS,
            dt_s: DT_S,
            target_speed_rad_s: TARGET_SPEED_RAD_S,
            radius_min_m: 0.3,
            radius_max_m: 1.5,
            k1: K1,
            k2: K2,
            first_link_m: 1.0,
            l2_mean_m: 1.0,
            l2_amplitude_m: 0.25,
            l2_half_period_steps: 20.0,
            obs_noise_std_m: OBS_NOISE_STD_M,
            pinv_damping: 0.0,
            feedback: Feedback::Measured,
        }
    }
}

impl ControlConfig {
    /// The arm at step `k`.
    pub fn links_at(&self, k: usize) -> LinkLengths {
        let phase = std::f64::consts::PI * k as f64 / self.l2_half_period_steps;
        LinkLengths::new(
            self.first_link_m,
            self.l2_mean_m + self.l2_amplitude_m * phase.sin(),
        )
    }

    /// A static-arm, static-target variant: no telescoping, target speed 0.
    pub fn static_target(mut self) -> Self {
        self.target_speed_rad_s = 0.0;
        self.l2_amplitude_m = 0.0;
        self
    }

    /// `Ok` if the settings make a well-posed task (at least one step, finite values, `dt_s > 0`,
    /// `0 <= radius_min_m <= radius_max_m`, link lengths that stay positive, noise and
    /// damping `>= 0`), else an [`Error::InvalidArgument`] naming the setting.
    pub fn validate(&self) -> Result<()> {
        if self.n_steps == 0 {
            return Err(Error::InvalidArgument {
                name: "n_steps",
                reason: "must be at least 1".into(),
            });
        }
        let finite = [
            ("dt_s", self.dt_s),
            ("target_speed_rad_s", self.target_speed_rad_s),
            ("radius_min_m", self.radius_min_m),
            ("radius_max_m", self.radius_max_m),
            ("k1", self.k1),
            ("k2", self.k2),
            ("first_link_m", self.first_link_m),
            ("l2_mean_m", self.l2_mean_m),
            ("l2_amplitude_m", self.l2_amplitude_m),
            ("l2_half_period_steps", self.l2_half_period_steps),
        ];
        for (name, v) in finite {
            if !v.is_finite() {
                return Err(Error::InvalidArgument {
                    name,
                    reason: format!("must be finite, got {v}"),
                });
            }
        }
        if self.dt_s <= 0.0 {
            return Err(Error::InvalidArgument {
                name: "dt_s",
                reason: format!("must be > 0, got {}", self.dt_s),
            });
        }
        if !(0.0 <= self.radius_min_m && self.radius_min_m <= self.radius_max_m) {
            return Err(Error::InvalidArgument {
                name: "radius_min_m",
                reason: format!(
                    "need 0 <= radius_min_m <= radius_max_m, got {} and {}",
                    self.radius_min_m, self.radius_max_m
                ),
            });
        }
        if self.first_link_m <= 0.0 || self.l2_mean_m - self.l2_amplitude_m.abs() <= 0.0 {
            return Err(Error::InvalidArgument {
                name: "l2_mean_m",
                reason: "link lengths must stay positive".into(),
            });
        }
        if self.l2_half_period_steps == 0.0 {
            return Err(Error::InvalidArgument {
                name: "l2_half_period_steps",
                reason: "must not be 0".into(),
            });
        }
        check_nonneg("obs_noise_std_m", self.obs_noise_std_m)?;
        check_nonneg("pinv_damping", self.pinv_damping)
    }
}

/// The random part of one control run: where the arm starts and where the target is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControlStart {
    /// Initial joint angles (the arm starts at rest).
    pub joint_angles_rad: [f64; 2],
    /// Radius of the target's circle.
    pub radius_m: f64,
    /// Target angle at `k = 0`.
    pub start_angle_rad: f64,
}

impl ControlStart {
    /// Draw `q_0 ~ U(-π, π)²`, `r ~ U(radius_min, radius_max)`, `φ ~ U(-π, π)`.
    pub fn sample(config: &ControlConfig, rng: &mut Rng) -> Self {
        let q1 = uniform_angle(rng);
        let q2 = uniform_angle(rng);
        let radius_m =
            config.radius_min_m + (config.radius_max_m - config.radius_min_m) * rng.uniform();
        let start_angle_rad = uniform_angle(rng);
        ControlStart {
            joint_angles_rad: [q1, q2],
            radius_m,
            start_angle_rad,
        }
    }

    /// The target at step `k`.
    pub fn target_at(&self, config: &ControlConfig, k: usize) -> [f64; 2] {
        let a = self.start_angle_rad + config.target_speed_rad_s * config.dt_s * k as f64;
        let (s, c) = a.sin_cos();
        [self.radius_m * c, self.radius_m * s]
    }
}

/// What one control step did: the protocol's record of step `k`, handed to an observer
/// (see [`run_control`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControlStep {
    /// The step `k` (time `k · dt_s`).
    pub k: usize,
    /// The run's start and target.
    pub start: ControlStart,
    /// The arm at step `k`.
    pub link_lengths: LinkLengths,
    /// Joint angles `q_k` (unwrapped, as integrated).
    pub joint_angles_rad: [f64; 2],
    /// Joint velocities `q̇_k`.
    pub joint_velocities_rad_s: [f64; 2],
    /// Target `x_g(k)`.
    pub target_m: [f64; 2],
    /// True end effector `x_k`.
    pub end_effector_true_m: [f64; 2],
    /// The adapter's prediction at `q_k` after observing step `k`.
    pub end_effector_pred_m: [f64; 2],
    /// Control `u_k`.
    pub control_rad_s2: [f64; 2],
    /// `|x_k - x_g(k)|`, noise-free.
    pub error_m: f64,
}

/// Everything one control run did, step by step (all vectors have one entry per step).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlTrace {
    /// The adapter's label.
    pub method: String,
    /// The run's start and target.
    pub start: ControlStart,
    /// `|x_k - x_g(k)|`, noise-free.
    pub error_m: Vec<f64>,
    /// Joint angles `q_k` (unwrapped, as integrated).
    pub joint_angles_rad: Vec<[f64; 2]>,
    /// Joint velocities `q̇_k`.
    pub joint_velocities_rad_s: Vec<[f64; 2]>,
    /// Target `x_g(k)`.
    pub target_m: Vec<[f64; 2]>,
    /// True end effector `x_k`.
    pub end_effector_true_m: Vec<[f64; 2]>,
    /// The adapter's prediction at `q_k` after observing step `k`.
    pub end_effector_pred_m: Vec<[f64; 2]>,
    /// The arm at step `k`.
    pub link_lengths: Vec<LinkLengths>,
    /// Control `u_k`.
    pub control_rad_s2: Vec<[f64; 2]>,
}

impl ControlTrace {
    /// An empty trace of a run of `method` from `start`.
    pub fn new(method: impl Into<String>, start: ControlStart) -> Self {
        ControlTrace {
            method: method.into(),
            start,
            error_m: Vec::new(),
            joint_angles_rad: Vec::new(),
            joint_velocities_rad_s: Vec::new(),
            target_m: Vec::new(),
            end_effector_true_m: Vec::new(),
            end_effector_pred_m: Vec::new(),
            link_lengths: Vec::new(),
            control_rad_s2: Vec::new(),
        }
    }

    /// Append one step.
    pub fn push(&mut self, step: &ControlStep) {
        self.error_m.push(step.error_m);
        self.joint_angles_rad.push(step.joint_angles_rad);
        self.joint_velocities_rad_s
            .push(step.joint_velocities_rad_s);
        self.target_m.push(step.target_m);
        self.end_effector_true_m.push(step.end_effector_true_m);
        self.end_effector_pred_m.push(step.end_effector_pred_m);
        self.link_lengths.push(step.link_lengths);
        self.control_rad_s2.push(step.control_rad_s2);
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.error_m.len()
    }

    /// Whether it has no steps.
    pub fn is_empty(&self) -> bool {
        self.error_m.is_empty()
    }
}

/// Run the control loop once with `adapter` (which should be fresh or reset), drawing the
/// measurement noise from `noise_rng`; returns the error `|x_k - x_g(k)|` of every step.
///
/// `on_step` is called after every step with what the step did and the adapter that took
/// it (to log a run without running it twice; [`trace_control`] keeps everything).
///
/// Errors from the adapter are passed on. If the adapter's Jacobian is so wrong that the
/// arm's state stops being finite, the run ends with [`Error::NonFinite`].
pub fn run_control<A: ArmAdapter + ?Sized>(
    adapter: &mut A,
    config: &ControlConfig,
    start: &ControlStart,
    noise_rng: &mut Rng,
    mut on_step: impl FnMut(&ControlStep, &A),
) -> Result<Vec<f64>> {
    config.validate()?;
    if adapter.n_in() != 2 || adapter.n_out() != 2 {
        return Err(Error::ShapeMismatch {
            what: "adapter widths (n_in, n_out)".into(),
            expected: "(2, 2)".into(),
            got: format!("({}, {})", adapter.n_in(), adapter.n_out()),
        });
    }
    let mut errors = Vec::with_capacity(config.n_steps);
    let mut q = start.joint_angles_rad;
    let mut qd = [0.0f64; 2];
    let (mut pred, mut jac) = ([0.0f32; 2], [0.0f32; 4]);
    for k in 0..config.n_steps {
        let links = config.links_at(k);
        adapter.set_link_lengths(links);
        let x = links.end_effector(q);
        let z = [
            (x[0] + config.obs_noise_std_m * noise_rng.normal()) as f32,
            (x[1] + config.obs_noise_std_m * noise_rng.normal()) as f32,
        ];
        let qw = [wrap_angle(q[0]) as f32, wrap_angle(q[1]) as f32];
        adapter.observe(&qw, &z)?;
        adapter.predict_into(&qw, &mut pred)?;
        adapter.jacobian_into(&qw, &mut jac)?;
        let goal = start.target_at(config, k);
        let feedback = match config.feedback {
            Feedback::Measured => [f64::from(z[0]), f64::from(z[1])],
            Feedback::Predicted => [f64::from(pred[0]), f64::from(pred[1])],
        };
        let j = [
            [f64::from(jac[0]), f64::from(jac[1])],
            [f64::from(jac[2]), f64::from(jac[3])],
        ];
        let jp = pinv2(j, config.pinv_damping);
        let e = [feedback[0] - goal[0], feedback[1] - goal[1]];
        let u = [
            -config.k1 * (jp[0][0] * e[0] + jp[0][1] * e[1]) - config.k2 * qd[0],
            -config.k1 * (jp[1][0] * e[0] + jp[1][1] * e[1]) - config.k2 * qd[1],
        ];
        let error_m = (x[0] - goal[0]).hypot(x[1] - goal[1]);
        errors.push(error_m);
        on_step(
            &ControlStep {
                k,
                start: *start,
                link_lengths: links,
                joint_angles_rad: q,
                joint_velocities_rad_s: qd,
                target_m: goal,
                end_effector_true_m: x,
                end_effector_pred_m: [f64::from(pred[0]), f64::from(pred[1])],
                control_rad_s2: u,
                error_m,
            },
            adapter,
        );
        for i in 0..2 {
            qd[i] += u[i] * config.dt_s;
            q[i] += qd[i] * config.dt_s;
        }
        if let Some(index) = q.iter().chain(&qd).position(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: "arm state (q, q̇) after a control step",
                index,
                value: [q[0], q[1], qd[0], qd[1]][index],
            });
        }
    }
    Ok(errors)
}

/// [`run_control`], keeping everything the run did.
pub fn trace_control<A: ArmAdapter + ?Sized>(
    adapter: &mut A,
    config: &ControlConfig,
    start: &ControlStart,
    noise_rng: &mut Rng,
) -> Result<ControlTrace> {
    let mut trace = ControlTrace::new(adapter.name(), *start);
    run_control(adapter, config, start, noise_rng, |step, _| {
        trace.push(step)
    })?;
    Ok(trace)
}

//! The planar two-link arm: forward kinematics, its Jacobian, the task distribution over
//! link lengths, and motor-babbling data (appendix A of the paper).
//!
//! Joint angles are in radians, lengths and positions in metres (the paper's units are
//! arbitrary; calling them metres keeps the names honest). The end effector is
//!
//! ```text
//! x = l1 [cos q1, sin q1] + l2 [cos(q1 + q2), sin(q1 + q2)]
//! ```
//!
//! Every random draw comes from a [`Rng::stream`] keyed by the seed, a purpose tag and the
//! task / episode index, so a task's data do not depend on how many tasks are generated
//! or on the thread that generates them.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};
use smcd_core::rng::Rng;
use smcd_core::train::Dataset;
use smcd_core::{Error, Result};

/// Mean of the link-length distribution (paper: N(1, 0.3²)).
pub const LINK_MEAN_M: f64 = 1.0;
/// Standard deviation of the link-length distribution.
pub const LINK_STD_M: f64 = 0.3;
/// Lower clip of sampled link lengths.
pub const LINK_MIN_M: f64 = 0.3;
/// Upper clip of sampled link lengths.
pub const LINK_MAX_M: f64 = 1.7;
/// Standard deviation of a motor-babbling joint increment, `u ~ N(0, 1)`.
pub const BABBLING_STEP_STD_RAD: f64 = 1.0;
/// Standard deviation of the end-effector observation noise.
pub const OBS_NOISE_STD_M: f64 = 0.001;

/// Purpose tags mixed into the stream keys, so that streams for different purposes (and
/// training versus held-out tasks under the same seed) never coincide.
pub(crate) mod tag {
    pub const TRAIN_LINKS: u64 = 1;
    pub const TRAIN_EPISODE: u64 = 2;
    pub const HELDOUT_LINKS: u64 = 3;
    pub const HELDOUT_EPISODE: u64 = 4;
    pub const CONTROL_START: u64 = 5;
    pub const ADAPTER_SEED: u64 = 6;
    pub const SWEEP_SAMPLE: u64 = 7;

    /// The stream for `(seed, tag, a, b)`.
    pub fn stream(seed: u64, tag: u64, a: u64, b: u64) -> smcd_core::rng::Rng {
        smcd_core::rng::Rng::stream(seed, smcd_core::rng::Domain::User, (tag << 56) ^ a, b)
    }
}

/// Wrap an angle to `[-π, π)`.
#[inline]
pub fn wrap_angle(angle_rad: f64) -> f64 {
    let w = (angle_rad + PI).rem_euclid(2.0 * PI) - PI;
    // rem_euclid can return 2π for tiny negative inputs through rounding.
    if w >= PI { w - 2.0 * PI } else { w }
}

/// The two link lengths of an arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinkLengths {
    /// First (shoulder to elbow) link.
    pub l1_m: f64,
    /// Second (elbow to end effector) link.
    pub l2_m: f64,
}

impl Default for LinkLengths {
    fn default() -> Self {
        Self::NOMINAL
    }
}

impl LinkLengths {
    /// Both links of length 1, the mean of the task distribution.
    pub const NOMINAL: LinkLengths = LinkLengths {
        l1_m: 1.0,
        l2_m: 1.0,
    };

    /// An arm with these lengths.
    pub const fn new(l1_m: f64, l2_m: f64) -> Self {
        LinkLengths { l1_m, l2_m }
    }

    /// End-effector position at joint angles `q`.
    #[inline]
    pub fn end_effector(&self, joint_angles_rad: [f64; 2]) -> [f64; 2] {
        let [q1, q2] = joint_angles_rad;
        let (s1, c1) = q1.sin_cos();
        let (s12, c12) = (q1 + q2).sin_cos();
        [
            self.l1_m * c1 + self.l2_m * c12,
            self.l1_m * s1 + self.l2_m * s12,
        ]
    }

    /// The Jacobian `∂x/∂q` at `q`, as rows: `[[∂x/∂q1, ∂x/∂q2], [∂y/∂q1, ∂y/∂q2]]`.
    #[inline]
    pub fn jacobian(&self, joint_angles_rad: [f64; 2]) -> [[f64; 2]; 2] {
        let [q1, q2] = joint_angles_rad;
        let (s1, c1) = q1.sin_cos();
        let (s12, c12) = (q1 + q2).sin_cos();
        let (l1, l2) = (self.l1_m, self.l2_m);
        [
            [-l1 * s1 - l2 * s12, -l2 * s12],
            [l1 * c1 + l2 * c12, l2 * c12],
        ]
    }

    /// [`LinkLengths::end_effector`] for an `f32` input of length 2 (computed in `f64`).
    ///
    /// # Panics
    /// If `joint_angles_rad` does not have length 2.
    pub fn end_effector_f32(&self, joint_angles_rad: &[f32]) -> [f32; 2] {
        let x = self.end_effector(q_from_f32(joint_angles_rad));
        [x[0] as f32, x[1] as f32]
    }

    /// [`LinkLengths::jacobian`] for an `f32` input of length 2, row-major
    /// (`[∂x/∂q1, ∂x/∂q2, ∂y/∂q1, ∂y/∂q2]`), the layout of [`smcd_core::Adapter::jacobian_into`].
    ///
    /// # Panics
    /// If `joint_angles_rad` does not have length 2.
    pub fn jacobian_f32(&self, joint_angles_rad: &[f32]) -> [f32; 4] {
        let j = self.jacobian(q_from_f32(joint_angles_rad));
        [
            j[0][0] as f32,
            j[0][1] as f32,
            j[1][0] as f32,
            j[1][1] as f32,
        ]
    }

    /// Whether both lengths are finite and positive.
    pub fn is_valid(&self) -> bool {
        self.l1_m.is_finite() && self.l2_m.is_finite() && self.l1_m > 0.0 && self.l2_m > 0.0
    }

    /// `Ok` if both lengths are finite and positive, else an
    /// [`Error::InvalidArgument`] naming `link_lengths`.
    pub fn validate(&self) -> Result<()> {
        if self.is_valid() {
            Ok(())
        } else {
            Err(Error::InvalidArgument {
                name: "link_lengths",
                reason: format!(
                    "must be finite and > 0, got l1_m = {}, l2_m = {}",
                    self.l1_m, self.l2_m
                ),
            })
        }
    }
}

fn q_from_f32(q: &[f32]) -> [f64; 2] {
    assert_eq!(q.len(), 2, "a two-link arm has 2 joint angles");
    [f64::from(q[0]), f64::from(q[1])]
}

/// The distribution of tasks: each link length i.i.d. `N(mean, std²)` clipped to
/// `[min, max]` (paper: `N(1, 0.3²)` clipped to `[0.3, 1.7]`, the default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TaskDistribution {
    /// Mean link length.
    pub mean_m: f64,
    /// Standard deviation of a link length.
    pub std_m: f64,
    /// Lower clip.
    pub min_m: f64,
    /// Upper clip.
    pub max_m: f64,
}

impl Default for TaskDistribution {
    fn default() -> Self {
        TaskDistribution {
            mean_m: LINK_MEAN_M,
            std_m: LINK_STD_M,
            min_m: LINK_MIN_M,
            max_m: LINK_MAX_M,
        }
    }
}

impl TaskDistribution {
    /// Draw one arm.
    pub fn sample(&self, rng: &mut Rng) -> LinkLengths {
        let mut draw = || (self.mean_m + self.std_m * rng.normal()).clamp(self.min_m, self.max_m);
        let l1_m = draw();
        let l2_m = draw();
        LinkLengths { l1_m, l2_m }
    }

    /// `Ok` if the values are finite, `std_m >= 0` and `0 < min_m <= max_m`, else an
    /// [`Error::InvalidArgument`] naming `tasks`.
    pub fn validate(&self) -> Result<()> {
        let ok = [self.mean_m, self.std_m, self.min_m, self.max_m]
            .iter()
            .all(|v| v.is_finite())
            && self.std_m >= 0.0
            && self.min_m > 0.0
            && self.min_m <= self.max_m;
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidArgument {
                name: "tasks",
                reason: format!("need finite values, std >= 0 and 0 < min <= max, got {self:?}"),
            })
        }
    }
}

/// One motor-babbling trajectory of an arm: `q_0 ~ U(-π, π)²`, `q_{t+1} = wrap(q_t + u_t)`,
/// `u_t ~ N(0, step_std²)` per joint; each end effector observed with Gaussian noise.
///
/// Every buffer is `len × 2`, row-major, `f32` (the network's precision).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// The arm that produced it.
    pub links: LinkLengths,
    /// Joint angles `q_t`, wrapped to `[-π, π)`.
    pub joint_angles_rad: Vec<f32>,
    /// Observed (noisy) end effector `x_t + ε_t`.
    pub end_effector_obs_m: Vec<f32>,
    /// Noise-free end effector `x_t`.
    pub end_effector_true_m: Vec<f32>,
}

impl Trajectory {
    /// Number of steps.
    pub fn len(&self) -> usize {
        self.joint_angles_rad.len() / 2
    }
    /// Whether the trajectory has no steps.
    pub fn is_empty(&self) -> bool {
        self.joint_angles_rad.is_empty()
    }
    /// Joint angles at step `t`.
    pub fn q(&self, t: usize) -> &[f32] {
        &self.joint_angles_rad[2 * t..2 * t + 2]
    }
    /// Observed end effector at step `t`.
    pub fn obs(&self, t: usize) -> &[f32] {
        &self.end_effector_obs_m[2 * t..2 * t + 2]
    }
    /// True end effector at step `t`.
    pub fn truth(&self, t: usize) -> &[f32] {
        &self.end_effector_true_m[2 * t..2 * t + 2]
    }
}

/// A babbling trajectory of `n_steps` steps of the arm `links`, drawing from `rng`.
///
/// The spreads are not checked here: [`BabblingConfig::validate`] and
/// [`heldout_trajectory`] check them before they call this.
pub fn babbling_trajectory(
    links: LinkLengths,
    n_steps: usize,
    step_std_rad: f64,
    obs_noise_std_m: f64,
    rng: &mut Rng,
) -> Trajectory {
    let mut traj = Trajectory {
        links,
        joint_angles_rad: Vec::with_capacity(2 * n_steps),
        end_effector_obs_m: Vec::with_capacity(2 * n_steps),
        end_effector_true_m: Vec::with_capacity(2 * n_steps),
    };
    let mut q = [uniform_angle(rng), uniform_angle(rng)];
    for t in 0..n_steps {
        if t > 0 {
            for qi in &mut q {
                *qi = wrap_angle(*qi + step_std_rad * rng.normal());
            }
        }
        let x = links.end_effector(q);
        for i in 0..2 {
            traj.joint_angles_rad.push(q[i] as f32);
            traj.end_effector_true_m.push(x[i] as f32);
            traj.end_effector_obs_m
                .push((x[i] + obs_noise_std_m * rng.normal()) as f32);
        }
    }
    traj
}

/// Uniform in `[-π, π)`.
pub(crate) fn uniform_angle(rng: &mut Rng) -> f64 {
    wrap_angle(-PI + 2.0 * PI * rng.uniform())
}

/// Settings of a motor-babbling training set (paper scale: e.g. 1000 tasks × 150 episodes
/// × 10 steps).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BabblingConfig {
    /// Number of tasks (arms).
    pub n_tasks: usize,
    /// Episodes per task; each starts from a fresh uniform `q_0`.
    pub episodes_per_task: usize,
    /// Steps per episode.
    pub steps_per_episode: usize,
    /// Standard deviation of a joint increment.
    pub step_std_rad: f64,
    /// Standard deviation of the observation noise.
    pub obs_noise_std_m: f64,
    /// Where the arms come from.
    pub tasks: TaskDistribution,
    /// Seed of every draw.
    pub seed: u64,
}

impl Default for BabblingConfig {
    fn default() -> Self {
        BabblingConfig {
            n_tasks: 1000,
            episodes_per_task: 150,
            steps_per_episode: 10,
            step_std_rad: BABBLING_STEP_STD_RAD,
            obs_noise_std_m: OBS_NOISE_STD_M,
            tasks: TaskDistribution::default(),
            seed: 0,
        }
    }
}

impl BabblingConfig {
    /// The arm of training task `t`.
    pub fn task_links(&self, t: usize) -> LinkLengths {
        self.tasks
            .sample(&mut tag::stream(self.seed, tag::TRAIN_LINKS, t as u64, 0))
    }

    /// Episode `e` of task `t`.
    pub fn episode(&self, t: usize, e: usize) -> Trajectory {
        let mut rng = tag::stream(self.seed, tag::TRAIN_EPISODE, t as u64, e as u64);
        babbling_trajectory(
            self.task_links(t),
            self.steps_per_episode,
            self.step_std_rad,
            self.obs_noise_std_m,
            &mut rng,
        )
    }

    /// `Ok` if every count is at least 1 and every spread finite and `>= 0`, else an
    /// [`Error::InvalidArgument`] naming the setting.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("n_tasks", self.n_tasks),
            ("episodes_per_task", self.episodes_per_task),
            ("steps_per_episode", self.steps_per_episode),
        ] {
            if v == 0 {
                return Err(Error::InvalidArgument {
                    name,
                    reason: "must be at least 1".into(),
                });
            }
        }
        check_nonneg("step_std_rad", self.step_std_rad)?;
        check_nonneg("obs_noise_std_m", self.obs_noise_std_m)?;
        self.tasks.validate()
    }
}

pub(crate) fn check_nonneg(name: &'static str, v: f64) -> Result<()> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(Error::InvalidArgument {
            name,
            reason: format!("must be finite and >= 0, got {v}"),
        })
    }
}

/// A motor-babbling training set: inputs `x = q` (2), targets `y` = observed end effector
/// (2), one dataset task per arm (`task_range(t)` holds task `t`'s episodes in order).
pub fn babbling_dataset(config: &BabblingConfig) -> Result<Dataset> {
    config.validate()?;
    let per_task = config.episodes_per_task * config.steps_per_episode;
    let len = config.n_tasks * per_task;
    let mut x = Vec::with_capacity(2 * len);
    let mut y = Vec::with_capacity(2 * len);
    for t in 0..config.n_tasks {
        for e in 0..config.episodes_per_task {
            let ep = config.episode(t, e);
            x.extend_from_slice(&ep.joint_angles_rad);
            y.extend_from_slice(&ep.end_effector_obs_m);
        }
    }
    let offsets = (0..=config.n_tasks).map(|t| t * per_task).collect();
    Dataset::new(x, y, 2, 2, offsets)
}

/// The held-out set `smcd train` reports a model's error on: 50 fresh arms × 10 episodes
/// from the distribution and babbling of `train` (the training set's configuration), under
/// a seed derived from its seed, so no arm or episode coincides with a training one.
pub fn heldout_babbling(train: &BabblingConfig) -> BabblingConfig {
    BabblingConfig {
        n_tasks: 50,
        episodes_per_task: 10,
        seed: train.seed ^ 0x0048_454c_444f_5554,
        ..train.clone()
    }
}

/// Held-out task `t` under `seed`: its arm (drawn from `tasks`, from streams disjoint from
/// every [`BabblingConfig`] under any seed) and one babbling trajectory of `n_steps`.
///
/// # Errors
/// [`Error::InvalidArgument`] for a bad task distribution or a negative or non-finite
/// spread (`step_std_rad`, `obs_noise_std_m`).
pub fn heldout_trajectory(
    seed: u64,
    t: usize,
    tasks: &TaskDistribution,
    n_steps: usize,
    step_std_rad: f64,
    obs_noise_std_m: f64,
) -> Result<Trajectory> {
    tasks.validate()?;
    check_nonneg("step_std_rad", step_std_rad)?;
    check_nonneg("obs_noise_std_m", obs_noise_std_m)?;
    let links = tasks.sample(&mut tag::stream(seed, tag::HELDOUT_LINKS, t as u64, 0));
    let mut rng = tag::stream(seed, tag::HELDOUT_EPISODE, t as u64, 0);
    Ok(babbling_trajectory(
        links,
        n_steps,
        step_std_rad,
        obs_noise_std_m,
        &mut rng,
    ))
}

/// The Moore–Penrose pseudo-inverse of a 2×2 matrix (rows), through its closed-form
/// singular value decomposition, with optional damping.
///
/// Each singular value `s` is inverted as `s / (s² + λ²)` with `λ = damping`
/// (damped least squares); with `damping = 0` this is the exact pseudo-inverse, where
/// singular values below `1e-12 · s_max` count as zero (as numpy's `pinv` does with its
/// `rcond`). A zero matrix gives a zero pseudo-inverse. Non-finite input gives NaN.
pub fn pinv2(a: [[f64; 2]; 2], damping: f64) -> [[f64; 2]; 2] {
    let [[p, q], [r, s]] = a;
    // a = R(φ) · diag(σ1, σ2) · R(θ), with σ1 >= |σ2| and σ2 signed.
    let e = 0.5 * (p + s);
    let f = 0.5 * (p - s);
    let g = 0.5 * (r + q);
    let h = 0.5 * (r - q);
    let qq = e.hypot(h);
    let rr = f.hypot(g);
    let s1 = qq + rr;
    let s2 = qq - rr;
    let a1 = g.atan2(f);
    let a2 = h.atan2(e);
    let theta = 0.5 * (a2 - a1);
    let phi = 0.5 * (a2 + a1);
    let tol = 1e-12 * s1;
    let inv = |sv: f64| {
        if damping > 0.0 {
            sv / (sv * sv + damping * damping)
        } else if sv.abs() <= tol || sv == 0.0 {
            0.0
        } else {
            1.0 / sv
        }
    };
    let (i1, i2) = (inv(s1), inv(s2));
    // a⁺ = R(θ)ᵀ · diag(i1, i2) · R(φ)ᵀ, R(α) = [[cos α, -sin α], [sin α, cos α]].
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    let rt = [[ct, st], [-st, ct]];
    let pt = [[cp, sp], [-sp, cp]];
    let d = [i1, i2];
    let mut out = [[0.0; 2]; 2];
    for i in 0..2 {
        for j in 0..2 {
            out[i][j] = (0..2).map(|k| rt[i][k] * d[k] * pt[k][j]).sum();
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mul(a: [[f64; 2]; 2], b: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
        let mut c = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                c[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j];
            }
        }
        c
    }

    fn close(a: [[f64; 2]; 2], b: [[f64; 2]; 2], tol: f64) -> bool {
        (0..2).all(|i| (0..2).all(|j| (a[i][j] - b[i][j]).abs() <= tol))
    }

    #[test]
    fn pinv_of_invertible_is_inverse() {
        let mut rng = Rng::from_seed(1);
        for _ in 0..1000 {
            let a = [[rng.normal(), rng.normal()], [rng.normal(), rng.normal()]];
            let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
            if det.abs() < 1e-3 {
                continue;
            }
            let inv = [
                [a[1][1] / det, -a[0][1] / det],
                [-a[1][0] / det, a[0][0] / det],
            ];
            let p = pinv2(a, 0.0);
            let scale = inv.iter().flatten().fold(1.0f64, |m, v| m.max(v.abs()));
            assert!(close(p, inv, 1e-9 * scale), "{a:?}: {p:?} vs {inv:?}");
        }
    }

    #[test]
    fn pinv_of_singular_satisfies_penrose_conditions() {
        let mut rng = Rng::from_seed(2);
        for _ in 0..200 {
            let (u, v) = ([rng.normal(), rng.normal()], [rng.normal(), rng.normal()]);
            let a = [[u[0] * v[0], u[0] * v[1]], [u[1] * v[0], u[1] * v[1]]];
            let p = pinv2(a, 0.0);
            assert!(close(mul(mul(a, p), a), a, 1e-9));
            assert!(close(mul(mul(p, a), p), p, 1e-6));
            let ap = mul(a, p);
            assert!((ap[0][1] - ap[1][0]).abs() < 1e-9, "A A+ symmetric");
            let pa = mul(p, a);
            assert!((pa[0][1] - pa[1][0]).abs() < 1e-9, "A+ A symmetric");
        }
        assert_eq!(pinv2([[0.0; 2]; 2], 0.0), [[0.0; 2]; 2]);
        assert_eq!(pinv2([[0.0; 2]; 2], 0.1), [[0.0; 2]; 2]);
    }

    #[test]
    fn damping_bounds_the_gain() {
        let a = [[1.0, 0.0], [0.0, 1e-9]];
        let p = pinv2(a, 0.1);
        assert!((p[0][0] - 1.0 / 1.01).abs() < 1e-12);
        assert!(p[1][1].abs() < 1e-6);
    }

    #[test]
    fn wrap_angle_range() {
        for &a in &[-10.0, -PI, -1e-17, 0.0, PI, 3.0 * PI, 7.5] {
            let w = wrap_angle(a);
            assert!((-PI..PI).contains(&w), "{a} -> {w}");
            assert!(((a - w) / (2.0 * PI) - ((a - w) / (2.0 * PI)).round()).abs() < 1e-9);
        }
    }

    #[test]
    fn dataset_shape_and_offsets() {
        let cfg = BabblingConfig {
            n_tasks: 3,
            episodes_per_task: 4,
            steps_per_episode: 5,
            ..Default::default()
        };
        let d = babbling_dataset(&cfg).unwrap();
        assert_eq!(d.len(), 60);
        assert_eq!(d.n_tasks(), 3);
        assert_eq!(d.task_range(1), 20..40);
        let links = cfg.task_links(1);
        for i in d.task_range(1) {
            let x = links.end_effector_f32(&d.x()[2 * i..2 * i + 2]);
            for k in 0..2 {
                assert!((x[k] - d.y()[2 * i + k]).abs() < 0.01);
            }
        }
    }
}

//! Scripted pilots: a landing strategy, a skill and a style per operator, and the
//! [`Pilot`] that flies one episode with them through the sticks.
//!
//! ## How a pilot flies
//! Every control step the pilot looks at the state `reaction_delay` ago (its reaction
//! time), reads the drone's position `lead_s` ahead along its velocity (anticipation),
//! misjudges the platform's position and height by its habit plus a bias drawn once per
//! episode, and runs a guidance law of its strategy that gives a desired velocity `v_d`.
//! It tracks `v_d` as a person flying an angle-mode drone would: a desired acceleration
//! `a = k_v (v_d - v)` with `k_v = 4 ζ² k_p · aggressiveness` (at most 4.5 /s; the
//! position loop has damping ratio `ζ`: below 1 the pilot overshoots), tilted into bank
//! and pitch `atan(a / g)`, and a throttle for the thrust `m (g + a_z) / (cos roll cos
//! pitch)`. It holds its start heading with the yaw stick, or (`nose_in`) turns the nose
//! toward the platform until within 1 m. Its personal trims add to the throttle and yaw
//! sticks, and its hand adds Ornstein–Uhlenbeck stick noise (correlation time 0.3 s).
//! Heights are of the drone's bottom above the platform's top (`rel_z -
//! collider_half_z`).
//!
//! ## Pilots differ in what they command
//! Two pilots at the same relative state command differently, not only because they
//! visit different states: each has its own cruise height and descent rate (at one height
//! one climbs while the other sinks), approach side (`approach_curl`: it swings in from
//! its left or its right), gains and aggressiveness, anticipation, how early it starts
//! down, heading habit, trims, and a habitual misjudgement of where the platform is. On
//! the default study a copy of the multi-task network fine-tuned on one known operator's
//! own training landings has a 25 % lower held-out command MSE on that operator than the
//! pooled network (and a 2.5 % higher one on another operator of the same strategy):
//! [`per_operator_fit`](super::per_operator_fit), `examples/drone_operator_fit.rs`. Before
//! these differences (styles of speeds and heights only, twice the stick noise) the same
//! diagnostic found 1.6 % at best, nothing for an adaptation to find.

//! ## Strategies
//! - [`Strategy::VerticalDescent`]: fly to above the platform at a cruise height, wait
//!   until within `align_tolerance` and slow, then descend vertically.
//! - [`Strategy::DiagonalGlide`]: one straight glide toward a point at the flare height
//!   above the platform, then a short vertical settle.
//! - [`Strategy::SteppedDescent`]: like the vertical descent, but come down in steps of
//!   `step_height`, hovering `step_hold` at each to re-centre.
//! - [`Strategy::LowApproach`]: first drop to a low height just above the platform's
//!   top, fly there level, then settle.
//!
//! In every descent the sink rate falls linearly from `descent_speed` at the flare
//! height to `touchdown_speed` at the top; a pilot holds height while farther than
//! `descent_align_tolerance` from the (perceived) centre, and cuts the motors once its
//! perceived height is below 3 cm.
//!
//! ## Skill
//! An operator's skill level `s ∈ [0, 1]` interpolates each [`SkillParams`] entry
//! between [`SkillParams::NOVICE`] (`s = 0`) and [`SkillParams::EXPERT`] (`s = 1`); a
//! population draws `s ~ N(0.5, 0.25²)` clipped to `[0, 1]` and scales each entry by an
//! individual factor `exp(0.15 N(0, 1))`, so operators of equal level still differ.
//! Its misjudgement is split: a habit ([`OperatorParams::aim_habit_m`]) drawn with the
//! skill's full standard deviation, and a per-episode bias with
//! [`EPISODE_MISJUDGEMENT_SHARE`] of it. Style ([`StyleParams`]) is drawn independently
//! of skill. The skill *class* label is
//! not `s` but is measured from outcomes (see [`labels`](super::labels)).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};
use smcd_core::rng::Rng;
use smcd_core::{Error, Result};

use super::airframe::{Airframe, AngleMode, GRAVITY_M_S2};
use super::env::EnvConfig;
use super::state::{Command, DroneState, wrap_pi};

/// A landing strategy (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Strategy {
    /// Approach at a cruise height, then descend vertically.
    VerticalDescent,
    /// One straight glide to above the platform, then settle.
    DiagonalGlide,
    /// Approach at a cruise height, then descend in steps with hovering pauses.
    SteppedDescent,
    /// Drop to just above the platform's height, approach level, settle.
    LowApproach,
}

impl Strategy {
    /// Every strategy, in code order.
    pub const ALL: [Strategy; 4] = [
        Strategy::VerticalDescent,
        Strategy::DiagonalGlide,
        Strategy::SteppedDescent,
        Strategy::LowApproach,
    ];

    /// The strategy's name.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::VerticalDescent => "vertical_descent",
            Strategy::DiagonalGlide => "diagonal_glide",
            Strategy::SteppedDescent => "stepped_descent",
            Strategy::LowApproach => "low_approach",
        }
    }

    /// Its code (the index in [`Strategy::ALL`]).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The strategy of a code.
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(usize::from(code)).copied()
    }

    /// Whether the strategy flies an approach at height and then a separate descent
    /// over the platform (vertical and stepped descent): its trajectories change phase
    /// once, after most of the horizontal distance and little of the height.
    pub fn is_two_phase(self) -> bool {
        matches!(self, Strategy::VerticalDescent | Strategy::SteppedDescent)
    }
}

impl std::fmt::Display for Strategy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Strategy {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Strategy::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| Error::InvalidArgument {
                name: "strategy",
                reason: format!(
                    "unknown strategy {s:?} (expected one of {})",
                    Strategy::ALL.map(Strategy::name).join(", ")
                ),
            })
    }
}

/// The parameters that make a pilot good or bad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SkillParams {
    /// The pilot acts on the state this long ago (rounded to control steps).
    pub reaction_delay_s: f32,
    /// Standard deviation of the per-episode misjudgement of the platform's centre, per
    /// horizontal axis.
    pub aim_bias_std_m: f32,
    /// Standard deviation of the per-episode misjudgement of the height.
    pub height_bias_std_m: f32,
    /// Stationary standard deviation of the stick noise (stick units).
    pub stick_noise_std: f32,
    /// Damping ratio `ζ` of the pilot's position loop (below 1: overshoot).
    pub damping_ratio: f32,
    /// Horizontal distance to the perceived centre (and speed below 0.3 m/s) at which
    /// the pilot ends the approach and starts down.
    pub align_tolerance_m: f32,
    /// During the descent the pilot holds height while farther than this from the
    /// perceived centre.
    pub descent_align_tolerance_m: f32,
    /// Sink rate at touchdown.
    pub touchdown_speed_m_s: f32,
}

impl SkillParams {
    /// The worst pilot (`s = 0`).
    pub const NOVICE: SkillParams = SkillParams {
        reaction_delay_s: 0.35,
        aim_bias_std_m: 0.4,
        height_bias_std_m: 0.1,
        stick_noise_std: 0.05,
        damping_ratio: 0.5,
        align_tolerance_m: 0.7,
        descent_align_tolerance_m: 2.0,
        touchdown_speed_m_s: 0.9,
    };

    /// The best pilot (`s = 1`).
    pub const EXPERT: SkillParams = SkillParams {
        reaction_delay_s: 0.05,
        aim_bias_std_m: 0.03,
        height_bias_std_m: 0.01,
        stick_noise_std: 0.01,
        damping_ratio: 1.0,
        align_tolerance_m: 0.12,
        descent_align_tolerance_m: 0.3,
        touchdown_speed_m_s: 0.25,
    };

    /// Linear interpolation from [`SkillParams::NOVICE`] (`level = 0`) to
    /// [`SkillParams::EXPERT`] (`level = 1`); `level` is clipped to `[0, 1]`.
    pub fn at_level(level: f32) -> Self {
        let s = level.clamp(0.0, 1.0);
        let (n, e) = (Self::NOVICE.to_array(), Self::EXPERT.to_array());
        Self::from_array(std::array::from_fn(|i| (1.0 - s) * n[i] + s * e[i]))
    }

    fn to_array(self) -> [f32; 8] {
        [
            self.reaction_delay_s,
            self.aim_bias_std_m,
            self.height_bias_std_m,
            self.stick_noise_std,
            self.damping_ratio,
            self.align_tolerance_m,
            self.descent_align_tolerance_m,
            self.touchdown_speed_m_s,
        ]
    }

    fn from_array(a: [f32; 8]) -> Self {
        SkillParams {
            reaction_delay_s: a[0],
            aim_bias_std_m: a[1],
            height_bias_std_m: a[2],
            stick_noise_std: a[3],
            damping_ratio: a[4],
            align_tolerance_m: a[5],
            descent_align_tolerance_m: a[6],
            touchdown_speed_m_s: a[7],
        }
    }

    fn validate(&self) -> Result<()> {
        let a = self.to_array();
        let ok = a.iter().all(|v| v.is_finite() && *v >= 0.0)
            && self.damping_ratio > 0.0
            && self.touchdown_speed_m_s > 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidArgument {
                name: "skill",
                reason: format!(
                    "needs finite values >= 0, damping and touchdown speed > 0, got {self:?}"
                ),
            })
        }
    }
}

/// How a pilot likes to fly, independent of how well.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StyleParams {
    /// Position loop gain `k_p` (desired speed per metre of error).
    pub position_gain_per_s: f32,
    /// Top speed of the approach.
    pub cruise_speed_m_s: f32,
    /// Height of the approach above the platform's top (vertical and stepped descent).
    pub cruise_height_m: f32,
    /// Height of the level approach (low approach).
    pub low_height_m: f32,
    /// Sink rate above the flare height.
    pub descent_speed_m_s: f32,
    /// Below this height the sink rate eases to the touchdown speed; also the glide's
    /// aim height.
    pub flare_height_m: f32,
    /// Height of each step (stepped descent).
    pub step_height_m: f32,
    /// Hover time at each step (stepped descent).
    pub step_hold_s: f32,
    /// Yaw stick per radian of heading drift from the start heading, in rad/s (0: the
    /// pilot leaves the yaw stick alone).
    pub yaw_hold_gain_per_s: f32,
    /// Multiplier of the velocity loop's gain `k_v` (below 1 gentle, above 1 aggressive
    /// on the sticks).
    pub aggressiveness: f32,
    /// Sideways share of the approach velocity: the pilot swings in on a curve, from its
    /// left (> 0, turning counter-clockwise about the platform) or its right (< 0).
    pub approach_curl: f32,
    /// How early the descent starts: a factor on the skill's alignment tolerance (the
    /// distance from the perceived centre at which the approach ends).
    pub descent_start_factor: f32,
    /// How far ahead the pilot reads the drone's position: it flies as if the drone were
    /// at `position + lead · velocity` (0: no anticipation).
    pub lead_s: f32,
    /// Whether the pilot turns the nose toward the platform while farther than 1 m from
    /// it (with the yaw gain `max(yaw_hold_gain, 1)`), rather than holding its start
    /// heading.
    pub nose_in: bool,
    /// Personal throttle trim added to every command (stick units; the pilot does not
    /// compensate it: its drone settles a little above or below where it aims).
    pub throttle_trim: f32,
    /// Personal yaw trim added to every command (stick units: a pilot who leaves the yaw
    /// stick alone turns slowly, one who holds the heading holds it a little off).
    pub yaw_trim: f32,
}

impl StyleParams {
    /// The ranges each entry is drawn from, uniformly. Wide on purpose: two pilots at
    /// the same relative state command differently (one climbs to its cruise height where
    /// the other sinks to its own, one swings in from the left and one from the right, one
    /// holds a little more throttle), so that adapting to the pilot at hand pays.
    /// `nose_in` is drawn after them, true with probability 1/2.
    pub const RANGES: [(&'static str, [f32; 2]); 15] = [
        ("position_gain_per_s", [0.5, 1.3]),
        ("cruise_speed_m_s", [1.0, 2.5]),
        ("cruise_height_m", [0.7, 2.6]),
        ("low_height_m", [0.35, 0.7]),
        ("descent_speed_m_s", [0.3, 1.2]),
        ("flare_height_m", [0.3, 0.7]),
        ("step_height_m", [0.3, 0.6]),
        ("step_hold_s", [0.5, 1.5]),
        ("yaw_hold_gain_per_s", [0.0, 2.0]),
        ("aggressiveness", [0.7, 1.8]),
        ("approach_curl", [-1.0, 1.0]),
        ("descent_start_factor", [0.6, 1.4]),
        ("throttle_trim", [-0.015, 0.015]),
        ("yaw_trim", [-0.1, 0.1]),
        ("lead_s", [0.0, 0.6]),
    ];

    /// Draw a style.
    pub fn sample(rng: &mut Rng) -> Self {
        let a: [f32; 15] = std::array::from_fn(|i| {
            let [lo, hi] = Self::RANGES[i].1;
            lo + (hi - lo) * rng.uniform() as f32
        });
        let nose_in = rng.uniform() < 0.5;
        StyleParams {
            position_gain_per_s: a[0],
            cruise_speed_m_s: a[1],
            cruise_height_m: a[2],
            low_height_m: a[3],
            descent_speed_m_s: a[4],
            flare_height_m: a[5],
            step_height_m: a[6],
            step_hold_s: a[7],
            yaw_hold_gain_per_s: a[8],
            aggressiveness: a[9],
            approach_curl: a[10],
            descent_start_factor: a[11],
            throttle_trim: a[12],
            yaw_trim: a[13],
            lead_s: a[14],
            nose_in,
        }
    }

    /// The same style without the personal quirks that are not about skill: no curl, no
    /// trims, no lead, heading hold, aggressiveness and descent-start factor 1.
    pub fn plain(self) -> Self {
        StyleParams {
            aggressiveness: 1.0,
            approach_curl: 0.0,
            descent_start_factor: 1.0,
            throttle_trim: 0.0,
            yaw_trim: 0.0,
            lead_s: 0.0,
            nose_in: false,
            ..self
        }
    }

    fn validate(&self) -> Result<()> {
        let positive = [
            self.position_gain_per_s,
            self.cruise_speed_m_s,
            self.cruise_height_m,
            self.low_height_m,
            self.descent_speed_m_s,
            self.flare_height_m,
            self.step_height_m,
            self.aggressiveness,
            self.descent_start_factor,
        ];
        let ok_lead = self.lead_s.is_finite() && self.lead_s >= 0.0;
        let ok = positive.iter().all(|v| v.is_finite() && *v > 0.0)
            && ok_lead
            && self.approach_curl.is_finite()
            && [self.throttle_trim, self.yaw_trim]
                .iter()
                .all(|t| t.is_finite() && t.abs() <= 1.0)
            && self.step_hold_s.is_finite()
            && self.step_hold_s >= 0.0
            && self.yaw_hold_gain_per_s.is_finite()
            && self.yaw_hold_gain_per_s >= 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidArgument {
                name: "style",
                reason: format!(
                    "needs finite positive gains, speeds, heights and factors, trims in [-1, 1], got {self:?}"
                ),
            })
        }
    }
}

/// How skill is spread over a population of operators.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PopulationConfig {
    /// Mean of the skill level.
    pub skill_mean: f32,
    /// Standard deviation of the skill level (then clipped to `[0, 1]`).
    pub skill_std: f32,
    /// Standard deviation of the log of each operator's individual factor on each skill
    /// entry.
    pub skill_jitter: f32,
}

impl Default for PopulationConfig {
    fn default() -> Self {
        PopulationConfig {
            skill_mean: 0.5,
            skill_std: 0.25,
            skill_jitter: 0.15,
        }
    }
}

impl PopulationConfig {
    /// Check the fields.
    pub fn validate(&self) -> Result<()> {
        let ok = self.skill_mean.is_finite()
            && self.skill_std.is_finite()
            && self.skill_std >= 0.0
            && self.skill_jitter.is_finite()
            && self.skill_jitter >= 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidArgument {
                name: "population",
                reason: format!("needs finite values, std and jitter >= 0, got {self:?}"),
            })
        }
    }
}

/// Everything that defines one operator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OperatorParams {
    /// The landing strategy.
    pub strategy: Strategy,
    /// The latent skill level `s ∈ [0, 1]` the skill was built from.
    pub skill_level: f32,
    /// Skill parameters.
    pub skill: SkillParams,
    /// Style parameters.
    pub style: StyleParams,
    /// The pilot's habitual misjudgement of the platform's centre, the same in every
    /// episode (world `x`, `y`, m; the per-episode misjudgement adds to it).
    pub aim_habit_m: [f32; 2],
    /// The habitual misjudgement of the height, the same in every episode (m).
    pub height_habit_m: f32,
}

/// Share of a sampled operator's misjudgement standard deviation that is drawn anew each
/// episode; its habit ([`OperatorParams::aim_habit_m`]) has the full standard deviation.
pub const EPISODE_MISJUDGEMENT_SHARE: f32 = 0.6;

impl OperatorParams {
    /// An operator of exactly `level` (no individual factors) with this style.
    pub fn at_level(strategy: Strategy, level: f32, style: StyleParams) -> Self {
        OperatorParams {
            strategy,
            skill_level: level.clamp(0.0, 1.0),
            skill: SkillParams::at_level(level),
            style,
            aim_habit_m: [0.0; 2],
            height_habit_m: 0.0,
        }
    }

    /// Draw an operator of `strategy` from a population: level, individual factors,
    /// style.
    pub fn sample(strategy: Strategy, population: &PopulationConfig, rng: &mut Rng) -> Self {
        let level =
            (population.skill_mean + population.skill_std * rng.normal() as f32).clamp(0.0, 1.0);
        let base = SkillParams::at_level(level).to_array();
        let skill = SkillParams::from_array(std::array::from_fn(|i| {
            base[i] * (population.skill_jitter * rng.normal() as f32).exp()
        }));
        let style = StyleParams::sample(rng);
        // A habit of the full misjudgement spread, and a smaller one anew each episode.
        let aim_habit_m = [
            skill.aim_bias_std_m * rng.normal() as f32,
            skill.aim_bias_std_m * rng.normal() as f32,
        ];
        let height_habit_m = skill.height_bias_std_m * rng.normal() as f32;
        let skill = SkillParams {
            aim_bias_std_m: EPISODE_MISJUDGEMENT_SHARE * skill.aim_bias_std_m,
            height_bias_std_m: EPISODE_MISJUDGEMENT_SHARE * skill.height_bias_std_m,
            ..skill
        };
        OperatorParams {
            strategy,
            skill_level: level,
            skill,
            style,
            aim_habit_m,
            height_habit_m,
        }
    }

    /// Check the fields.
    pub fn validate(&self) -> Result<()> {
        self.skill.validate()?;
        self.style.validate()?;
        let habits = [
            self.aim_habit_m[0],
            self.aim_habit_m[1],
            self.height_habit_m,
        ];
        if habits.iter().all(|h| h.is_finite()) {
            Ok(())
        } else {
            Err(Error::InvalidArgument {
                name: "operator",
                reason: format!("needs finite habits, got {habits:?}"),
            })
        }
    }
}

/// What the pilot is doing (its own intent, not a label).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PilotMode {
    /// Low approach only: dropping to the low height before flying to the platform.
    Drop,
    /// Flying toward the platform (the glide included).
    Approach,
    /// Coming down over the platform.
    Descent,
    /// Motors cut after touchdown.
    Cutoff,
}

/// Perceived height below which the pilot cuts the motors.
const CUTOFF_HEIGHT_M: f32 = 0.03;
/// Horizontal speed below which the pilot deems itself slow enough to start down.
const ALIGN_SPEED_M_S: f32 = 0.3;
/// Correlation time of the stick noise.
const NOISE_TIME_S: f32 = 0.3;
/// Fastest climb the pilot asks for.
const MAX_CLIMB_M_S: f32 = 1.0;
/// Largest velocity-loop gain `k_v` of any pilot (faster tracking meets the attitude
/// loop's lag and oscillates).
const MAX_VELOCITY_GAIN_PER_S: f32 = 4.5;
/// Top horizontal speed during the descent.
const DESCENT_XY_SPEED_M_S: f32 = 0.5;

/// One operator flying one episode: the operator's parameters plus its memory (what it
/// saw, its misjudgements, its stick noise, its mode). Deterministic given its `Rng`.
#[derive(Debug, Clone)]
pub struct Pilot {
    params: OperatorParams,
    airframe: Airframe,
    angle_mode: AngleMode,
    dt_s: f32,
    rng: Rng,
    history: VecDeque<DroneState>,
    delay_steps: usize,
    aim_bias_m: [f32; 2],
    height_bias_m: f32,
    noise: [f32; 4],
    mode: PilotMode,
    level_m: f32,
    hold_left_s: f32,
    yaw_ref_rad: Option<f32>,
    step: usize,
    descent_step: Option<usize>,
}

impl Pilot {
    /// A pilot for an episode in an environment of `env`; draws its misjudgements from
    /// `rng` now and its stick noise from it as it flies.
    pub fn new(params: OperatorParams, env: &EnvConfig, mut rng: Rng) -> Result<Self> {
        params.validate()?;
        env.validate()?;
        let dt_s = env.control_dt_s();
        let sk = params.skill;
        let aim_bias_m = [
            params.aim_habit_m[0] + sk.aim_bias_std_m * rng.normal() as f32,
            params.aim_habit_m[1] + sk.aim_bias_std_m * rng.normal() as f32,
        ];
        let height_bias_m = params.height_habit_m + sk.height_bias_std_m * rng.normal() as f32;
        let delay_steps = (sk.reaction_delay_s / dt_s).round() as usize;
        let mode = if params.strategy == Strategy::LowApproach {
            PilotMode::Drop
        } else {
            PilotMode::Approach
        };
        Ok(Pilot {
            params,
            airframe: env.airframe,
            angle_mode: env.angle_mode,
            dt_s,
            rng,
            history: VecDeque::with_capacity(delay_steps + 1),
            delay_steps,
            aim_bias_m,
            height_bias_m,
            noise: [0.0; 4],
            mode,
            level_m: f32::INFINITY,
            hold_left_s: 0.0,
            yaw_ref_rad: None,
            step: 0,
            descent_step: None,
        })
    }

    /// The operator's parameters.
    pub fn params(&self) -> &OperatorParams {
        &self.params
    }

    /// What the pilot is doing now.
    pub fn mode(&self) -> PilotMode {
        self.mode
    }

    /// The first control step at which the pilot was in [`PilotMode::Descent`].
    pub fn descent_step(&self) -> Option<usize> {
        self.descent_step
    }

    /// The pilot's reaction delay in control steps.
    pub fn delay_steps(&self) -> usize {
        self.delay_steps
    }

    /// The stick command for the state just observed (call once per control step, in
    /// order: the pilot remembers what it saw).
    pub fn command(&mut self, state: &DroneState) -> Command {
        if self.history.len() > self.delay_steps {
            self.history.pop_front();
        }
        self.history.push_back(*state);
        let seen = self.history[0];
        let cmd = self.fly(&seen);
        self.step += 1;
        cmd
    }

    fn fly(&mut self, s: &DroneState) -> Command {
        let st = self.params.style;
        let sk = self.params.skill;
        let kp = st.position_gain_per_s;
        let lead = st.lead_s;
        let px = s.rel_position_m[0] + lead * s.velocity_m_s[0] - self.aim_bias_m[0];
        let py = s.rel_position_m[1] + lead * s.velocity_m_s[1] - self.aim_bias_m[1];
        let h = s.rel_position_m[2] + lead * s.velocity_m_s[2]
            - self.airframe.collider_half_extents_m[2]
            - self.height_bias_m;
        let v = s.velocity_m_s;
        let dist = px.hypot(py);
        let speed_xy = v[0].hypot(v[1]);
        let toward = |vmax: f32| saturate([-kp * px, -kp * py], vmax);
        // The approach swings in on the pilot's side: a sideways share of the velocity.
        let curl = st.approach_curl;
        let swing =
            |v: [f32; 2], vmax: f32| saturate([v[0] - curl * v[1], v[1] + curl * v[0]], vmax);
        let hold_height =
            |target: f32| (kp * (target - h)).clamp(-st.descent_speed_m_s, MAX_CLIMB_M_S);
        let align_tolerance_m = sk.align_tolerance_m * st.descent_start_factor;
        let aligned = dist < align_tolerance_m && speed_xy < ALIGN_SPEED_M_S;

        // Mode transitions.
        match (self.params.strategy, self.mode) {
            (_, PilotMode::Cutoff) => {}
            (Strategy::LowApproach, PilotMode::Drop) => {
                // Down to the low height, or as low as the drone settles (a throttle trim
                // holds it a little off) after at least a second of dropping.
                self.hold_left_s += self.dt_s;
                let settled = self.hold_left_s >= 1.0 && v[2].abs() < 0.1;
                if h < st.low_height_m + 0.1 || (settled && h < st.low_height_m + 0.5) {
                    self.mode = PilotMode::Approach;
                    self.hold_left_s = 0.0;
                }
            }
            (Strategy::DiagonalGlide, PilotMode::Approach) => {
                if dist < align_tolerance_m.max(0.1) {
                    self.start_descent(h);
                }
            }
            (_, PilotMode::Approach) => {
                if aligned {
                    self.start_descent(h);
                }
            }
            (_, PilotMode::Descent) => {
                if h < CUTOFF_HEIGHT_M {
                    self.mode = PilotMode::Cutoff;
                }
            }
            (_, PilotMode::Drop) => self.mode = PilotMode::Approach,
        }

        // Desired velocity.
        let (vxy, vz) = match self.mode {
            PilotMode::Cutoff => return Command::MOTORS_OFF,
            PilotMode::Drop => ([0.0, 0.0], hold_height(st.low_height_m)),
            PilotMode::Approach => match self.params.strategy {
                Strategy::DiagonalGlide => {
                    let e = [-px, -py, st.flare_height_m - h];
                    let n = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
                    let scale = if kp * n > st.cruise_speed_m_s {
                        st.cruise_speed_m_s / n
                    } else {
                        kp
                    };
                    let vxy = [scale * e[0], scale * e[1]];
                    (swing(vxy, vxy[0].hypot(vxy[1])), scale * e[2])
                }
                Strategy::LowApproach => (
                    swing(toward(st.cruise_speed_m_s), st.cruise_speed_m_s),
                    hold_height(st.low_height_m),
                ),
                _ => (
                    swing(toward(st.cruise_speed_m_s), st.cruise_speed_m_s),
                    hold_height(st.cruise_height_m),
                ),
            },
            PilotMode::Descent => {
                let sink = self.sink_rate(h);
                let mut vz = -sink;
                if self.params.strategy == Strategy::SteppedDescent {
                    vz = self.stepped_sink(h, vz);
                }
                if dist > sk.descent_align_tolerance_m {
                    vz = hold_height(h);
                }
                (toward(DESCENT_XY_SPEED_M_S), vz)
            }
        };

        // Velocity tracking through the sticks.
        // No hand tracks faster than MAX_VELOCITY_GAIN (the attitude loop lags behind).
        let kv = (4.0 * sk.damping_ratio * sk.damping_ratio * kp * st.aggressiveness)
            .min(MAX_VELOCITY_GAIN_PER_S);
        let a_max = GRAVITY_M_S2 * (0.9 * self.angle_mode.max_tilt_rad).tan();
        let a_xy = saturate([kv * (vxy[0] - v[0]), kv * (vxy[1] - v[1])], a_max);
        let a_z = kv * (vz - v[2]);
        let (sy, cy) = s.yaw_rad.sin_cos();
        let a_fwd = cy * a_xy[0] + sy * a_xy[1];
        let a_left = -sy * a_xy[0] + cy * a_xy[1];
        let tilt = self.angle_mode.max_tilt_rad;
        let pitch = (a_fwd / GRAVITY_M_S2).atan() / tilt;
        let roll = (-a_left / GRAVITY_M_S2).atan() / tilt;
        let tilt_cos = (s.roll_rad.cos() * s.pitch_rad.cos()).max(0.5);
        let thrust = self.airframe.mass_kg * (GRAVITY_M_S2 + a_z) / tilt_cos;
        let throttle = self.angle_mode.throttle_for(&self.airframe, thrust);
        let mut yaw_gain = st.yaw_hold_gain_per_s;
        if st.nose_in && self.mode != PilotMode::Descent && dist > 1.0 {
            // Nose toward the platform; the heading held from here on is the latest.
            self.yaw_ref_rad = Some((-py).atan2(-px));
            yaw_gain = yaw_gain.max(1.0);
        }
        let yaw_ref = *self.yaw_ref_rad.get_or_insert(s.yaw_rad);
        let yaw = -yaw_gain * wrap_pi(s.yaw_rad - yaw_ref) / self.angle_mode.max_yaw_rate_rad_s;

        // The hand's noise.
        let decay = (-self.dt_s / NOISE_TIME_S).exp();
        let kick = sk.stick_noise_std * (1.0 - decay * decay).sqrt();
        for n in &mut self.noise {
            *n = decay * *n + kick * self.rng.normal() as f32;
        }
        Command {
            throttle: throttle + st.throttle_trim + 0.5 * self.noise[0],
            roll: roll + self.noise[1],
            pitch: pitch + self.noise[2],
            yaw: yaw + st.yaw_trim + self.noise[3],
        }
        .clipped()
    }

    fn start_descent(&mut self, h: f32) {
        self.mode = PilotMode::Descent;
        self.descent_step.get_or_insert(self.step);
        self.level_m = h - self.params.style.step_height_m;
        self.hold_left_s = 0.0;
    }

    /// Sink rate at perceived height `h`: `descent_speed` above the flare height, easing
    /// linearly to `touchdown_speed` at the top.
    fn sink_rate(&self, h: f32) -> f32 {
        let st = self.params.style;
        let touch = self.params.skill.touchdown_speed_m_s;
        let frac = (h / st.flare_height_m).clamp(0.0, 1.0);
        touch + (st.descent_speed_m_s - touch).max(0.0) * frac
    }

    /// The stepped descent: sink to the current level, hover `step_hold`, next level;
    /// below the flare height no more pauses.
    fn stepped_sink(&mut self, h: f32, sink_vz: f32) -> f32 {
        let st = self.params.style;
        if self.level_m < st.flare_height_m {
            return sink_vz;
        }
        if self.hold_left_s > 0.0 {
            self.hold_left_s -= self.dt_s;
            if self.hold_left_s <= 0.0 {
                self.level_m -= st.step_height_m;
            }
            return (st.position_gain_per_s * (self.level_m - h))
                .clamp(-st.descent_speed_m_s, MAX_CLIMB_M_S);
        }
        if h <= self.level_m {
            self.hold_left_s = st.step_hold_s.max(self.dt_s);
            return 0.0;
        }
        sink_vz
    }
}

/// `v` scaled down to length `max` if longer.
fn saturate(v: [f32; 2], max: f32) -> [f32; 2] {
    let n = v[0].hypot(v[1]);
    if n > max && n > 0.0 {
        [v[0] * max / n, v[1] * max / n]
    } else {
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skill_interpolates_between_novice_and_expert() {
        assert_eq!(SkillParams::at_level(0.0), SkillParams::NOVICE);
        assert_eq!(SkillParams::at_level(1.0), SkillParams::EXPERT);
        let mid = SkillParams::at_level(0.5);
        assert!((mid.damping_ratio - 0.75).abs() < 1e-6);
        assert_eq!(SkillParams::at_level(2.0), SkillParams::EXPERT);
    }

    #[test]
    fn strategy_names_round_trip() {
        for s in Strategy::ALL {
            assert_eq!(s.name().parse::<Strategy>().unwrap(), s);
            assert_eq!(Strategy::from_code(s.code()), Some(s));
        }
        assert!("hover".parse::<Strategy>().is_err());
        assert_eq!(Strategy::from_code(4), None);
    }

    #[test]
    fn delay_replays_old_states() {
        let env = EnvConfig::default();
        let mut style = StyleParams::sample(&mut Rng::from_seed(1));
        style.yaw_hold_gain_per_s = 0.0;
        let mut params = OperatorParams::at_level(Strategy::VerticalDescent, 1.0, style);
        params.skill.stick_noise_std = 0.0;
        params.skill.aim_bias_std_m = 0.0;
        params.skill.height_bias_std_m = 0.0;
        params.skill.reaction_delay_s = 0.1; // 2 control steps
        let mut pilot = Pilot::new(params, &env, Rng::from_seed(2)).unwrap();
        assert_eq!(pilot.delay_steps(), 2);
        let mut state = DroneState {
            rel_position_m: [-5.0, 0.0, 1.5],
            velocity_m_s: [0.0; 3],
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad: 0.0,
            body_rates_rad_s: [0.0; 3],
            platform_half_extents_m: [0.5, 0.5],
            platform_height_m: 0.5,
        };
        let first = pilot.command(&state);
        assert!(first.pitch > 0.0, "platform ahead: pitch forward");
        state.rel_position_m[0] = 5.0; // now the platform is behind
        assert_eq!(
            pilot.command(&state),
            first,
            "still reacting to the first state"
        );
        assert_eq!(pilot.command(&state), first);
        assert!(
            pilot.command(&state).pitch < 0.0,
            "after the delay, pitch back"
        );
    }
}

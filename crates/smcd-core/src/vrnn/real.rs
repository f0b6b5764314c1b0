//! The float type the VRNN computes in: `f32` for training and inference, `f64` for the
//! finite-difference checks of its gradients and Jacobians (the same code in both).

use std::fmt::Debug;
use std::ops::Neg;

use crate::mlp::Activation;

/// A real scalar faer can multiply, with the few functions the VRNN needs.
pub(crate) trait Real:
    faer::traits::RealField + Copy + Default + Debug + Send + Sync + Neg<Output = Self> + 'static
{
    /// `v` rounded to this type.
    fn of(v: f64) -> Self;
    /// `v` in this type (exact for `f32` and `f64`).
    fn of_f32(v: f32) -> Self;
    /// This value as `f64`.
    fn to_f64(self) -> f64;
    /// `e^self`.
    fn exp(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// `ln(1 + self)`, accurate near zero.
    fn ln_1p(self) -> Self;
    /// `e^self - 1`, accurate near zero.
    fn exp_m1(self) -> Self;
    /// Hyperbolic tangent.
    fn tanh(self) -> Self;
    /// The larger of two values.
    fn max(self, other: Self) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn of(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn of_f32(v: f32) -> Self {
        f64::from(v)
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn exp(self) -> Self {
        f64::exp(self)
    }
    #[inline(always)]
    fn ln(self) -> Self {
        f64::ln(self)
    }
    #[inline(always)]
    fn ln_1p(self) -> Self {
        f64::ln_1p(self)
    }
    #[inline(always)]
    fn exp_m1(self) -> Self {
        f64::exp_m1(self)
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        f64::tanh(self)
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        f64::max(self, other)
    }
}

/// `f32`'s `exp`, `ln`, `ln_1p` and `tanh` are the polynomial versions of [`fast`]: inline
/// and branch-free, so that loops over them vectorise, and the same bits on every machine
/// and vector width. (libm's `f32` functions are calls the compiler cannot vectorise: the
/// GRU's `tanhf` alone was 14% of a training epoch.) `exp_m1` (ELU only) is libm's.
impl Real for f32 {
    #[inline(always)]
    fn of(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn of_f32(v: f32) -> Self {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    #[inline(always)]
    fn exp(self) -> Self {
        fast::exp(self)
    }
    #[inline(always)]
    fn ln(self) -> Self {
        fast::ln(self)
    }
    #[inline(always)]
    fn ln_1p(self) -> Self {
        fast::ln_1p(self)
    }
    #[inline(always)]
    fn exp_m1(self) -> Self {
        f32::exp_m1(self)
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        fast::tanh(self)
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        f32::max(self, other)
    }
}

/// Polynomial `f32` elementary functions (the Cephes `expf` / `logf` approximations),
/// written with `+ - * /`, comparisons and bit moves only: no call, no table, no
/// contraction into fused multiply-adds, so the compiler may vectorise them and every
/// machine rounds them alike. Each is within a few units in the last place of the exact
/// value (tests compare them with `f64` over their ranges).
pub(crate) mod fast {
    /// `e^x`, for `x` clamped to `[-87, 88]` (below, `e^-87 ≈ 1.6e-38` instead of a
    /// smaller or subnormal value; above, `e^88 ≈ 1.7e38` instead of overflow). NaN stays
    /// NaN.
    #[inline(always)]
    pub(crate) fn exp(x: f32) -> f32 {
        const LOG2E: f32 = std::f32::consts::LOG2_E;
        // ln 2 in two parts: `n · LN2_HI` is exact for |n| < 2^9.
        const LN2_HI: f32 = 0.693_359_4;
        const LN2_LO: f32 = -2.121_944_4e-4;
        // 1.5 · 2^23: adding and subtracting it rounds to the nearest integer.
        const ROUND: f32 = 12_582_912.0;
        let x = x.clamp(-87.0, 88.0);
        let n = (x * LOG2E + ROUND) - ROUND;
        let r = (x - n * LN2_HI) - n * LN2_LO;
        let mut p = 1.987_569_1e-4f32;
        p = p * r + 1.398_199_9e-3;
        p = p * r + 8.333_452e-3;
        p = p * r + 4.166_579_6e-2;
        p = p * r + 1.666_666_5e-1;
        p = p * r + 0.5; // Cephes's 5.0000001201e-1, which rounds to 0.5 in f32.
        let e_r = p * (r * r) + r + 1.0;
        // 2^n for n in [-126, 127], from the float n + 127 + 2^23, whose low mantissa
        // bits are the integer n + 127 (integer operations only, which vectorise; a NaN
        // gives some power of two, and the product stays NaN).
        let biased = (n + (127.0 + 8_388_608.0)).to_bits() & 0xff;
        let scale = f32::from_bits(biased << 23);
        e_r * scale
    }

    /// The natural logarithm of a positive normal `x` (anything else: libm's `ln`).
    #[inline(always)]
    pub(crate) fn ln(x: f32) -> f32 {
        if !(x.is_normal() && x > 0.0) {
            return f32::ln(x);
        }
        const SQRT_HALF: f32 = std::f32::consts::FRAC_1_SQRT_2;
        let bits = x.to_bits();
        // x = m · 2^e with m in [0.5, 1).
        let e = ((bits >> 23) as i32) - 126;
        let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f00_0000);
        // Then f = m' - 1 with m' in [√½, √2).
        let below = m < SQRT_HALF;
        let e = (if below { e - 1 } else { e }) as f32;
        let f = if below { (m + m) - 1.0 } else { m - 1.0 };
        let z = f * f;
        let mut y = 7.037_683_6e-2f32;
        y = y * f - 1.151_461e-1;
        y = y * f + 1.167_699_9e-1;
        y = y * f - 1.242_014_1e-1;
        y = y * f + 1.424_932_3e-1;
        y = y * f - 1.666_805_8e-1;
        y = y * f + 2.000_071_4e-1;
        y = y * f - 2.499_999_4e-1;
        y = y * f + 3.333_333e-1;
        y = y * f * z;
        y += e * -2.121_944_4e-4;
        y += z * -0.5;
        (f + y) + e * 0.693_359_4
    }

    /// `ln(1 + u)` for `u > -1`, accurate for small `|u|`: `ln(w) · u / (w - 1)` with
    /// `w = 1 + u` rounded (the quotient undoes the rounding of `w`; `u` itself where
    /// `w = 1`).
    #[inline(always)]
    pub(crate) fn ln_1p(u: f32) -> f32 {
        let w = 1.0 + u;
        let d = w - 1.0;
        if d == 0.0 { u } else { ln(w) * (u / d) }
    }

    /// `tanh(x)`: an odd Taylor polynomial for `|x| < 1/4`, else `(1 - t) / (1 + t)` with
    /// `t = e^{-2|x|}`, with the sign of `x`.
    #[inline(always)]
    pub(crate) fn tanh(x: f32) -> f32 {
        let a = x.abs();
        let t = exp(-2.0 * a);
        let big = (1.0 - t) / (1.0 + t);
        let z = x * x;
        // x - x³/3 + 2x⁵/15 - 17x⁷/315 + 62x⁹/2835 - 1382x¹¹/155925 (the next term is
        // below 3e-10 relative at 1/4).
        let mut p = -1382.0f32 / 155_925.0;
        p = p * z + 62.0 / 2835.0;
        p = p * z - 17.0 / 315.0;
        p = p * z + 2.0 / 15.0;
        p = p * z - 1.0 / 3.0;
        let small = a + a * z * p;
        let y = if a < 0.25 { small } else { big };
        y.copysign(x)
    }
}

/// `act(z)`.
#[inline(always)]
pub(crate) fn activate<T: Real>(act: Activation, z: T) -> T {
    match act {
        Activation::Relu => z.max(T::zero()),
        Activation::Tanh => z.tanh(),
        Activation::Elu => {
            if z > T::zero() {
                z
            } else {
                z.exp_m1()
            }
        }
    }
}

/// `act'(z)` written in terms of the output `y = act(z)` (what the tapes keep).
#[inline(always)]
pub(crate) fn activation_slope<T: Real>(act: Activation, y: T) -> T {
    match act {
        Activation::Relu => {
            if y > T::zero() {
                T::one()
            } else {
                T::zero()
            }
        }
        Activation::Tanh => T::one() - y * y,
        // y = e^z - 1 for z ≤ 0, so e^z = y + 1.
        Activation::Elu => {
            if y > T::zero() {
                T::one()
            } else {
                y + T::one()
            }
        }
    }
}

/// The logistic function `1 / (1 + e^-a)`, without overflow for large `|a|`.
#[inline(always)]
pub(crate) fn sigmoid<T: Real>(a: T) -> T {
    // 1 / (1 + e^-a) for a ≥ 0, e^a / (1 + e^a) below: one exp of -|a| and a select.
    let negative = a < T::zero();
    let e = (if negative { a } else { -a }).exp();
    let numerator = if negative { e } else { T::one() };
    numerator / (T::one() + e)
}

/// `ln(1 + e^a)`, without overflow for large `a`; its derivative is [`sigmoid`].
#[inline(always)]
pub(crate) fn softplus<T: Real>(a: T) -> T {
    let abs = if a < T::zero() { -a } else { a };
    a.max(T::zero()) + (-abs).exp().ln_1p()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every activation's slope (from its output) is the central difference of the
    /// activation, and softplus's is the sigmoid, at points on both sides of zero.
    #[test]
    fn slopes_match_central_differences() {
        let h = 1e-6;
        for act in [Activation::Relu, Activation::Tanh, Activation::Elu] {
            for &z in &[-2.3f64, -0.4, 0.3, 1.7] {
                let fd = (activate(act, z + h) - activate(act, z - h)) / (2.0 * h);
                let got = activation_slope(act, activate(act, z));
                assert!((fd - got).abs() < 1e-8, "{act:?} at {z}: {got} vs {fd}");
            }
        }
        for &a in &[-40.0f64, -3.0, -0.2, 0.0, 0.5, 4.0, 40.0] {
            let fd = (softplus(a + h) - softplus(a - h)) / (2.0 * h);
            assert!((fd - sigmoid(a)).abs() < 1e-8, "softplus' at {a}");
            assert!(softplus(a) > 0.0 && softplus(a).is_finite());
        }
        assert_eq!(softplus(800.0f64), 800.0);
        assert_eq!(sigmoid(-800.0f64), 0.0);
    }

    /// Relative error of `got` against the exact `want`, in units of f32's epsilon.
    fn ulps(got: f32, want: f64) -> f64 {
        (f64::from(got) - want).abs() / (want.abs() * f64::from(f32::EPSILON))
    }

    /// The polynomial f32 functions against f64 libm on dense grids of their ranges, in
    /// relative error: `exp` and `ln` within 1 ε (f32's epsilon), `ln_1p` and `tanh`
    /// within 1.5 ε (also near 0), the sigmoid and softplus built on them within 2 ε.
    #[test]
    fn fast_f32_functions_match_f64() {
        let grid =
            |lo: f64, hi: f64, n: usize| (0..=n).map(move |i| lo + (hi - lo) * i as f64 / n as f64);
        let mut worst = [0.0f64; 6];
        for x in grid(-87.0, 88.0, 400_000) {
            let x = x as f32;
            worst[0] = worst[0].max(ulps(fast::exp(x), f64::from(x).exp()));
        }
        for x in grid(-30.0, 30.0, 200_000).map(f64::exp) {
            let x = x as f32;
            worst[1] = worst[1].max(ulps(fast::ln(x), f64::from(x).ln()));
        }
        for u in grid(-0.5, 1.0, 200_000).chain(grid(-1e-6, 1e-6, 2_000)) {
            let u = u as f32;
            worst[2] = worst[2].max(ulps(fast::ln_1p(u), f64::from(u).ln_1p()));
        }
        for x in grid(-12.0, 12.0, 400_000).chain(grid(-1e-3, 1e-3, 2_000)) {
            let x = x as f32;
            worst[3] = worst[3].max(ulps(fast::tanh(x), f64::from(x).tanh()));
        }
        for a in grid(-80.0, 80.0, 400_000) {
            let a = a as f32;
            let exact = 1.0 / (1.0 + (-f64::from(a)).exp());
            worst[4] = worst[4].max(ulps(sigmoid(a), exact));
            let exact = f64::from(a).max(0.0) + (-f64::from(a).abs()).exp().ln_1p();
            worst[5] = worst[5].max(ulps(softplus(a), exact));
        }
        let bounds = [1.0, 1.0, 1.5, 1.5, 2.0, 2.0];
        for (name, (w, b)) in ["exp", "ln", "ln_1p", "tanh", "sigmoid", "softplus"]
            .iter()
            .zip(worst.iter().zip(bounds))
        {
            assert!(*w < b, "{name}: {w:.2} ε");
        }
        // The clamped ends, NaN, and the exact points.
        assert_eq!(fast::exp(0.0), 1.0);
        assert_eq!(fast::exp(-1000.0), fast::exp(-87.0));
        assert!(fast::exp(1000.0).is_finite() && fast::exp(f32::NAN).is_nan());
        assert_eq!(fast::ln(1.0), 0.0);
        assert!(fast::ln(0.0) == f32::NEG_INFINITY && fast::ln(-1.0).is_nan());
        assert_eq!(fast::tanh(0.0), 0.0);
        assert_eq!(fast::tanh(-30.0), -1.0);
        assert!(fast::tanh(f32::NAN).is_nan());
    }
}

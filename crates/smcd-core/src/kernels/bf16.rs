//! bf16 matrix products with f32 accumulation for the rollout's opt-in bf16 precision:
//! AVX-512 BF16's `vdpbf16ps` (two bf16 products per f32 lane and instruction).
//!
//! A layer's weights are packed once into panels of [`NR`] output units; the batch is
//! row-major (row `i` the candidate `i`), so that one product writes the next product's
//! input in place: `out[i, j] = act(Σ_k x[i, k] w[j, k] + b_j) · scale_j`, rounded to
//! bf16 for the next layer, or kept in f32 for the last. Every output value is one
//! accumulator summed over `k` in a fixed order, so the result does not depend on the
//! split of the panels over threads.
//!
//! The first layer (the state and action columns, a few dozen inputs) runs in f32 on the
//! same panels: its input keeps f32 precision and its cost is a few percent of a call.

use std::arch::x86_64::*;

use crate::kernels::{PANEL, PREFETCH_AHEAD, prefetch_column};

/// Output units per panel (two vectors of 16 f32).
pub(crate) const NR: usize = 32;
/// Rows (candidates) per tile of the micro-kernels.
pub(crate) const MR: usize = 12;

/// Whether this CPU runs the bf16 kernels (AVX-512F, BW and BF16).
pub(crate) fn available() -> bool {
    is_x86_feature_detected!("avx512f")
        && is_x86_feature_detected!("avx512bw")
        && is_x86_feature_detected!("avx512bf16")
}

/// `x` rounded to the nearest bf16 (ties to even), as its bit pattern; NaN stays NaN.
pub(crate) fn to_bf16(x: f32) -> u16 {
    let b = x.to_bits();
    if x.is_nan() {
        return ((b >> 16) | 0x40) as u16;
    }
    (b.wrapping_add(0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

/// The f32 value of the bf16 bit pattern `h`.
#[cfg(test)]
pub(crate) fn from_bf16(h: u16) -> f32 {
    f32::from_bits(u32::from(h) << 16)
}

/// Panels of a layer with `n_out` units.
pub(crate) fn panels(n_out: usize) -> usize {
    n_out.div_ceil(NR)
}

/// A layer's weights `w` (`n_out × n_in`, row-major) in f32 panels: `data[(p·n_in + k)·NR
/// + j] = w[p·NR + j, k]`, zero past `n_out`; the bias padded with zeros.
#[derive(Debug, Clone)]
pub(crate) struct PackedF32 {
    pub(crate) n_in: usize,
    pub(crate) n_out: usize,
    data: Vec<f32>,
    pub(crate) bias: Vec<f32>,
}

impl PackedF32 {
    pub(crate) fn new(w: &[f32], bias: &[f32], n_out: usize, n_in: usize) -> Self {
        let p = panels(n_out);
        let mut data = vec![0.0f32; p * n_in * NR];
        for (o, row) in w.chunks_exact(n_in).enumerate() {
            let (pi, j) = (o / NR, o % NR);
            for (k, &v) in row.iter().enumerate() {
                data[(pi * n_in + k) * NR + j] = v;
            }
        }
        let mut b = vec![0.0f32; p * NR];
        b[..n_out].copy_from_slice(bias);
        PackedF32 {
            n_in,
            n_out,
            data,
            bias: b,
        }
    }
}

/// A layer's weights in bf16 panels of input pairs: `data[((p·q_n + q)·NR + j)·2 + e] =
/// bf16(w[p·NR + j, 2q + e])`, zero past `n_out` and `n_in`; the bias (f32) padded.
#[derive(Debug, Clone)]
pub(crate) struct PackedBf16 {
    pub(crate) n_in: usize,
    pub(crate) n_out: usize,
    pairs: usize,
    data: Vec<u16>,
    pub(crate) bias: Vec<f32>,
}

impl PackedBf16 {
    pub(crate) fn new(w: &[f32], bias: &[f32], n_out: usize, n_in: usize) -> Self {
        let p = panels(n_out);
        // Whole panels of inputs: pairs in multiples of 16, the height of an AMX tile.
        let pairs = panels(n_in) * NR / 2;
        let mut data = vec![0u16; p * pairs * NR * 2];
        for (o, row) in w.chunks_exact(n_in).enumerate() {
            let (pi, j) = (o / NR, o % NR);
            for (k, &v) in row.iter().enumerate() {
                data[((pi * pairs + k / 2) * NR + j) * 2 + k % 2] = to_bf16(v);
            }
        }
        let mut b = vec![0.0f32; p * NR];
        b[..n_out].copy_from_slice(bias);
        PackedBf16 {
            n_in,
            n_out,
            pairs,
            data,
            bias: b,
        }
    }

    /// The row stride (in bf16 values) of this layer's input, as the layer before writes
    /// it: [`input_stride`] of its width.
    pub(crate) fn input_stride(&self) -> usize {
        input_stride(self.n_in)
    }
}

/// The row stride (in bf16 values) of a layer input of `n_in` units: whole panels and one
/// cache line more. At a power-of-two stride the 16 rows of an input tile fall in a few
/// cache sets (a 1024-unit row is 2 KiB: 16 rows in 2 of L1's 64 sets) and evict each
/// other; the wide/last step took a fifth longer in its AMX tile loads so.
pub(crate) fn input_stride(n_in: usize) -> usize {
    panels(n_in) * NR + NR
}

/// A row-major `rows × cols` weight in bf16 panels of [`PANEL`] rows, for the prefix's
/// matrix-vector product under bf16 ([`panel_pieces`]): as [`crate::kernels::pack_panels`]
/// (panel `b`, column `j`: a piece of `PANEL` values), with each piece's 32-row groups
/// stored as 16 words, word `t` holding row `t` in its low half and row `t + 16` in its
/// high half, so that a shift and a mask turn a 64-byte load into two f32 vectors of rows.
pub(crate) fn pack_panels(w: &[f32], rows: usize, cols: usize) -> Vec<u16> {
    let panels = rows.div_ceil(PANEL);
    let mut out = vec![0u16; panels * cols * PANEL];
    for o in 0..rows {
        let (b, r) = (o / PANEL, o % PANEL);
        let (g, t) = (r / 32, r % 32);
        for j in 0..cols {
            out[(b * cols + j) * PANEL + g * 32 + (t % 16) * 2 + t / 16] = to_bf16(w[o * cols + j]);
        }
    }
    out
}

/// Panels `p0 .. p0 + n` of a [`pack_panels`] weight times one vector, given by its live
/// columns (`live`, increasing) and their values: `dst[p·PANEL + r] = Σ_l x_l · w[r, live_l]`
/// in f32, each output summed in the order of `live` (fused multiply-adds, as the f32
/// panels are).
///
/// # Safety
/// The CPU must have AVX-512F.
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn panel_pieces(
    packed: &[u16],
    cols: usize,
    live: &[u32],
    live_x: &[f32],
    p0: usize,
    n: usize,
    dst: &mut [f32],
) {
    assert!(packed.len() >= (p0 + n) * cols * PANEL && dst.len() >= n * PANEL);
    assert!(live_x.len() >= live.len() && live.iter().all(|&j| (j as usize) < cols));
    let high = _mm512_set1_epi32(0xFFFF_0000u32 as i32);
    for p in 0..n {
        let panel = &packed[(p0 + p) * cols * PANEL..(p0 + p + 1) * cols * PANEL];
        let mut acc = [_mm512_setzero_ps(); PANEL / 16];
        for (l, &j) in live.iter().enumerate() {
            prefetch_column(panel, live, l + PREFETCH_AHEAD);
            let xj = _mm512_set1_ps(live_x[l]);
            let piece = panel[j as usize * PANEL..].as_ptr();
            for g in 0..PANEL / 32 {
                // SAFETY: 32 values of the piece of column `j < cols`, within `panel`.
                let words = unsafe { _mm512_loadu_si512(piece.add(g * 32).cast()) };
                let lo = _mm512_castsi512_ps(_mm512_slli_epi32::<16>(words));
                let hi = _mm512_castsi512_ps(_mm512_and_si512(words, high));
                acc[2 * g] = _mm512_fmadd_ps(xj, lo, acc[2 * g]);
                acc[2 * g + 1] = _mm512_fmadd_ps(xj, hi, acc[2 * g + 1]);
            }
        }
        for (v, a) in acc.iter().enumerate() {
            // SAFETY: 16 values within `dst` (asserted).
            unsafe { _mm512_storeu_ps(dst[p * PANEL + v * 16..].as_mut_ptr(), *a) };
        }
    }
}

/// A raw pointer that a block of panels on another thread writes through; blocks write
/// disjoint columns.
#[derive(Clone, Copy)]
struct SendPtr<T>(*mut T);
// SAFETY: the blocks of `split_panels` write disjoint output columns.
unsafe impl<T> Send for SendPtr<T> {}
unsafe impl<T> Sync for SendPtr<T> {}

impl<T> SendPtr<T> {
    /// The pointer (a method, so that closures capture the wrapper, not its field).
    fn get(self) -> *mut T {
        self.0
    }
}

/// Run `f(p0, p1)` on `parts` fixed blocks of the panels `p0..p1`, on rayon's threads.
fn split_panels(p0: usize, p1: usize, parts: usize, f: &(impl Fn(usize, usize) + Sync)) {
    if parts <= 1 || p1 - p0 < 2 {
        f(p0, p1);
        return;
    }
    let left = parts / 2;
    let mid = p0 + (p1 - p0) * left / parts;
    #[cfg(feature = "parallel")]
    rayon::join(
        || split_panels(p0, mid, left, f),
        || split_panels(mid, p1, parts - left, f),
    );
    #[cfg(not(feature = "parallel"))]
    {
        split_panels(p0, mid, left, f);
        split_panels(mid, p1, parts - left, f);
    }
}

/// The first layer in f32: `out[i, :] = bf16(relu(Σ_{k ≥ k0} x[k·n + i] w[:, k] + bias) ·
/// scale)` for the `n` rows of the column-major `x` (`n × n_in`), into the row-major bf16
/// `out` (row stride `ldo`, the next layer's input stride). `bias` and `scale` are padded
/// to whole panels (`scale` zero in the padding, so padded units are zero).
///
/// # Safety
/// The CPU must have AVX-512F, BW and BF16 ([`available`]).
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn first_layer(
    w: &PackedF32,
    k0: usize,
    x: &[f32],
    n: usize,
    bias: &[f32],
    scale: &[f32],
    out: &mut [u16],
    ldo: usize,
    split: usize,
) {
    let p = panels(w.n_out);
    assert!(x.len() >= n * w.n_in && bias.len() >= p * NR && scale.len() >= p * NR);
    assert!(ldo >= p * NR && out.len() >= n * ldo);
    let o = SendPtr(out.as_mut_ptr());
    split_panels(0, p, split, &|p0, p1| {
        for pi in p0..p1 {
            let mut i0 = 0;
            while i0 < n {
                let m = (n - i0).min(MR);
                // SAFETY: the asserts bound every read and write; the caller checked the
                // CPU; this block writes only the columns of its panels.
                unsafe { f32_tile_dispatch(m, w, pi, k0, x, n, i0, bias, scale, o.get(), ldo) };
                i0 += m;
            }
        }
    });
}

/// A hidden layer in bf16: `out[i, :] = bf16(relu(x[i, :] · wᵀ + bias) · scale)` for the
/// `n` rows of the row-major bf16 `x` (stride `w.input_stride()`), into `out` (stride
/// `ldo`).
///
/// # Safety
/// The CPU must have AVX-512F, BW and BF16 ([`available`]).
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn hidden_layer(
    w: &PackedBf16,
    x: &[u16],
    n: usize,
    scale: &[f32],
    out: &mut [u16],
    ldo: usize,
    split: usize,
) {
    let p = panels(w.n_out);
    assert!(x.len() >= n * w.input_stride() && scale.len() >= p * NR);
    assert!(ldo >= p * NR && out.len() >= n * ldo);
    let store = Store::Hidden {
        scale,
        out: out.as_mut_ptr(),
        ldo,
    };
    // SAFETY: the caller checked the CPU; the asserts bound `out`.
    unsafe { bf16_layer(w, x, n, store, split, amx_available()) }
}

/// The last layer in bf16: `out[i, :] = x[i, :] · wᵀ + bias` in f32, row-major with stride
/// `ldo ≥` whole panels.
///
/// # Safety
/// The CPU must have AVX-512F, BW and BF16 ([`available`]).
pub(crate) unsafe fn last_layer(
    w: &PackedBf16,
    x: &[u16],
    n: usize,
    out: &mut [f32],
    ldo: usize,
    split: usize,
) {
    let p = panels(w.n_out);
    assert!(x.len() >= n * w.input_stride());
    assert!(ldo >= p * NR && out.len() >= n * ldo);
    let store = Store::Linear {
        out: out.as_mut_ptr(),
        ldo,
    };
    // SAFETY: the caller checked the CPU; the asserts bound `out`.
    unsafe { bf16_layer(w, x, n, store, split, amx_available()) }
}

/// A bf16 layer into `store`, on AMX tiles (`amx`) or AVX-512 BF16. The two sum in
/// different orders, so their results differ by rounding; each is deterministic.
///
/// # Safety
/// The CPU must have AVX-512 BF16, and AMX if `amx`; `store` must hold `n` rows of
/// whole panels; with `amx`, `x` must hold `n` rows rounded up to [`AMX_ROWS`].
unsafe fn bf16_layer(
    w: &PackedBf16,
    x: &[u16],
    n: usize,
    store: Store<'_>,
    split: usize,
    amx: bool,
) {
    if amx {
        // SAFETY: forwarded from the caller.
        return unsafe { amx_layer(w, x, n, store, split) };
    }
    let store = SendStore(store);
    split_panels(0, panels(w.n_out), split, &|p0, p1| {
        for pi in p0..p1 {
            let mut i0 = 0;
            while i0 < n {
                let m = (n - i0).min(MR);
                // SAFETY: as in `first_layer`.
                unsafe { bf16_tile_dispatch(m, w, pi, x, i0, store.get()) };
                i0 += m;
            }
        }
    });
}

/// Where a tile's sums go.
#[derive(Clone, Copy)]
enum Store<'a> {
    /// `bf16(relu(z + b) · scale)`.
    Hidden {
        scale: &'a [f32],
        out: *mut u16,
        ldo: usize,
    },
    /// `z + b` in f32.
    Linear { out: *mut f32, ldo: usize },
}

macro_rules! dispatch_m {
    ($m:expr, $f:ident, $($arg:expr),*) => {
        match $m {
            1 => $f::<1>($($arg),*),
            2 => $f::<2>($($arg),*),
            3 => $f::<3>($($arg),*),
            4 => $f::<4>($($arg),*),
            5 => $f::<5>($($arg),*),
            6 => $f::<6>($($arg),*),
            7 => $f::<7>($($arg),*),
            8 => $f::<8>($($arg),*),
            9 => $f::<9>($($arg),*),
            10 => $f::<10>($($arg),*),
            11 => $f::<11>($($arg),*),
            _ => $f::<12>($($arg),*),
        }
    };
}

#[allow(clippy::too_many_arguments)]
unsafe fn f32_tile_dispatch(
    m: usize,
    w: &PackedF32,
    pi: usize,
    k0: usize,
    x: &[f32],
    n: usize,
    i0: usize,
    bias: &[f32],
    scale: &[f32],
    out: *mut u16,
    ldo: usize,
) {
    // SAFETY: forwarded from the caller.
    unsafe { dispatch_m!(m, f32_tile, w, pi, k0, x, n, i0, bias, scale, out, ldo) }
}

unsafe fn bf16_tile_dispatch(
    m: usize,
    w: &PackedBf16,
    pi: usize,
    x: &[u16],
    i0: usize,
    store: Store<'_>,
) {
    // SAFETY: forwarded from the caller.
    unsafe { dispatch_m!(m, bf16_tile, w, pi, x, i0, store) }
}

/// Rows `i0 .. i0 + M` of panel `pi` of the first layer (see [`first_layer`]).
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn f32_tile<const M: usize>(
    w: &PackedF32,
    pi: usize,
    k0: usize,
    x: &[f32],
    n: usize,
    i0: usize,
    bias: &[f32],
    scale: &[f32],
    out: *mut u16,
    ldo: usize,
) {
    let mut acc = [[_mm512_setzero_ps(); 2]; M];
    let b = w.data[pi * w.n_in * NR..].as_ptr();
    let xp = x.as_ptr();
    for k in k0..w.n_in {
        // SAFETY: panel `pi` holds `n_in · NR` values; `x` holds `n · n_in`.
        unsafe {
            let b0 = _mm512_loadu_ps(b.add(k * NR));
            let b1 = _mm512_loadu_ps(b.add(k * NR + 16));
            for (r, acc) in acc.iter_mut().enumerate() {
                let xv = _mm512_set1_ps(*xp.add(k * n + i0 + r));
                acc[0] = _mm512_fmadd_ps(xv, b0, acc[0]);
                acc[1] = _mm512_fmadd_ps(xv, b1, acc[1]);
            }
        }
    }
    // SAFETY: the caller bounds the padded bias and scale and `out`'s rows.
    unsafe { store_hidden(&acc, pi, &bias[pi * NR..], &scale[pi * NR..], out, ldo, i0) }
}

/// Rows `i0 .. i0 + M` of panel `pi` of a bf16 layer.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn bf16_tile<const M: usize>(
    w: &PackedBf16,
    pi: usize,
    x: &[u16],
    i0: usize,
    store: Store<'_>,
) {
    let mut acc = [[_mm512_setzero_ps(); 2]; M];
    let lda = w.input_stride();
    let b = w.data[pi * w.pairs * NR * 2..].as_ptr();
    let xp = x[i0 * lda..].as_ptr();
    for q in 0..w.pairs {
        // SAFETY: panel `pi` holds `pairs · NR · 2` values; `x` holds `M` rows from `i0`.
        unsafe {
            let b0: __m512bh = std::mem::transmute(_mm512_loadu_si512(b.add(q * NR * 2).cast()));
            let b1: __m512bh =
                std::mem::transmute(_mm512_loadu_si512(b.add(q * NR * 2 + NR).cast()));
            for (r, acc) in acc.iter_mut().enumerate() {
                let pair = xp.add(r * lda + 2 * q).cast::<i32>().read_unaligned();
                let xv: __m512bh = std::mem::transmute(_mm512_set1_epi32(pair));
                acc[0] = _mm512_dpbf16_ps(acc[0], xv, b0);
                acc[1] = _mm512_dpbf16_ps(acc[1], xv, b1);
            }
        }
    }
    match store {
        // SAFETY: the caller bounds the padded scale and `out`'s rows.
        Store::Hidden { scale, out, ldo } => unsafe {
            store_hidden(
                &acc,
                pi,
                &w.bias[pi * NR..],
                &scale[pi * NR..],
                out,
                ldo,
                i0,
            )
        },
        Store::Linear { out, ldo } => {
            // SAFETY: the bias is padded to whole panels.
            let (b0, b1) = unsafe {
                (
                    _mm512_loadu_ps(w.bias.as_ptr().add(pi * NR)),
                    _mm512_loadu_ps(w.bias.as_ptr().add(pi * NR + 16)),
                )
            };
            for (r, acc) in acc.iter().enumerate() {
                // SAFETY: the caller bounds `out`'s rows and whole panels.
                unsafe {
                    let o = out.add((i0 + r) * ldo + pi * NR);
                    _mm512_storeu_ps(o, _mm512_add_ps(acc[0], b0));
                    _mm512_storeu_ps(o.add(16), _mm512_add_ps(acc[1], b1));
                }
            }
        }
    }
}

/// `out[i0 + r, panel pi] = bf16(relu(acc[r] + bias) · scale)` (`bias` and `scale` from the
/// panel's first unit).
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn store_hidden<const M: usize>(
    acc: &[[__m512; 2]; M],
    pi: usize,
    bias: &[f32],
    scale: &[f32],
    out: *mut u16,
    ldo: usize,
    i0: usize,
) {
    assert!(bias.len() >= NR && scale.len() >= NR);
    // SAFETY: the assert bounds the loads; the caller bounds `out`.
    unsafe {
        let (b0, b1) = (
            _mm512_loadu_ps(bias.as_ptr()),
            _mm512_loadu_ps(bias.as_ptr().add(16)),
        );
        let (s0, s1) = (
            _mm512_loadu_ps(scale.as_ptr()),
            _mm512_loadu_ps(scale.as_ptr().add(16)),
        );
        let zero = _mm512_setzero_ps();
        for (r, acc) in acc.iter().enumerate() {
            let z0 = _mm512_mul_ps(_mm512_max_ps(_mm512_add_ps(acc[0], b0), zero), s0);
            let z1 = _mm512_mul_ps(_mm512_max_ps(_mm512_add_ps(acc[1], b1), zero), s1);
            // Units 0..16 from z0 in the low half, 16..32 from z1.
            let h = _mm512_cvtne2ps_pbh(z1, z0);
            _mm512_storeu_si512(
                out.add((i0 + r) * ldo + pi * NR).cast(),
                std::mem::transmute::<__m512bh, __m512i>(h),
            );
        }
    }
}

/// Whether AMX's bf16 tiles are usable: the CPU has AMX-TILE and AMX-BF16 and Linux
/// granted this process the tile data state (`arch_prctl(ARCH_REQ_XCOMP_PERM,
/// XFEATURE_XTILEDATA)`, asked once).
pub(crate) fn amx_available() -> bool {
    static READY: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *READY.get_or_init(|| {
        if std::env::var_os("SMCD_NO_AMX").is_some() {
            return false;
        }
        // CPUID leaf 7: EDX bit 22 AMX-BF16, bit 24 AMX-TILE.
        let leaf7 = __cpuid_count(7, 0);
        let (bf16, tile) = ((leaf7.edx >> 22) & 1 == 1, (leaf7.edx >> 24) & 1 == 1);
        if !(bf16 && tile && available()) {
            return false;
        }
        request_tile_data()
    })
}

/// `arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`: whether Linux lets this process
/// use the tile registers.
#[cfg(target_os = "linux")]
fn request_tile_data() -> bool {
    const SYS_ARCH_PRCTL: i64 = 158;
    const ARCH_REQ_XCOMP_PERM: i64 = 0x1023;
    const XFEATURE_XTILEDATA: i64 = 18;
    let ret: i64;
    // SAFETY: the arch_prctl system call with these arguments only changes the process's
    // permitted register state; it reads and writes no memory of ours.
    unsafe {
        std::arch::asm!(
            "syscall",
            inlateout("rax") SYS_ARCH_PRCTL => ret,
            in("rdi") ARCH_REQ_XCOMP_PERM,
            in("rsi") XFEATURE_XTILEDATA,
            lateout("rcx") _,
            lateout("r11") _,
            options(nostack),
        );
    }
    ret == 0
}

#[cfg(not(target_os = "linux"))]
fn request_tile_data() -> bool {
    false
}

/// Rows per block of the AMX kernel (two tiles of 16).
pub(crate) const AMX_ROWS: usize = 32;

/// The tile configuration: palette 1, eight tiles of 16 rows × 64 bytes (tiles 0–3 the
/// f32 sums of a 32 × 32 block, 4–5 two 16-row slices of the input, 6–7 two 16-unit
/// halves of a panel).
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

const TILE_CONFIG: TileConfig = {
    let mut c = [0u8; 64];
    c[0] = 1;
    let mut t = 0;
    while t < 8 {
        c[16 + 2 * t] = 64;
        c[48 + t] = 16;
        t += 1;
    }
    TileConfig(c)
};

/// Zero the four sum tiles (`tmm0`–`tmm3`).
///
/// # Safety
/// The tile configuration must be loaded.
#[inline(always)]
unsafe fn zero_sums() {
    // SAFETY: forwarded from the caller.
    unsafe {
        std::arch::asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            options(nostack, nomem)
        );
    }
}

/// One chunk of 32 inputs into the sum tiles: two 16-row input tiles from `a0` and `a1`
/// (rows `a_stride` bytes apart) times a panel's chunk at `b0` (both 16-unit halves, or
/// the first only when the second is padding: `half`).
///
/// # Safety
/// The tile configuration must be loaded; 16 rows of 64 bytes from `a0` and `a1`, and
/// the chunk's 16 rows of 128 bytes from `b0`, must be readable.
#[inline(always)]
unsafe fn chunk_products(
    a0: *const u16,
    a1: *const u16,
    a_stride: usize,
    b0: *const u16,
    half: bool,
) {
    // SAFETY: forwarded from the caller.
    unsafe {
        if half {
            std::arch::asm!(
                "tileloadd tmm4, [{a0} + {sa}*1]",
                "tileloadd tmm5, [{a1} + {sa}*1]",
                "tileloadd tmm6, [{b0} + {sb}*1]",
                "tdpbf16ps tmm0, tmm4, tmm6",
                "tdpbf16ps tmm2, tmm5, tmm6",
                a0 = in(reg) a0,
                a1 = in(reg) a1,
                b0 = in(reg) b0,
                sa = in(reg) a_stride,
                sb = in(reg) NR * 4,
                options(nostack, readonly)
            );
            return;
        }
        std::arch::asm!(
            "tileloadd tmm4, [{a0} + {sa}*1]",
            "tileloadd tmm5, [{a1} + {sa}*1]",
            "tileloadd tmm6, [{b0} + {sb}*1]",
            "tileloadd tmm7, [{b1} + {sb}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            a0 = in(reg) a0,
            a1 = in(reg) a1,
            b0 = in(reg) b0,
            b1 = in(reg) b0.add(NR),
            sa = in(reg) a_stride,
            sb = in(reg) NR * 4,
            options(nostack, readonly)
        );
    }
}

/// Prefetch into L1 the panel chunk two after the one at `b0` (16 input pairs × [`NR`]
/// units × 2 values: 2 KiB, 32 lines).
///
/// # Safety
/// That chunk must be within the panels (the caller checks `c + 2 < chunks`).
#[inline(always)]
unsafe fn prefetch_chunk_after_next(b0: *const u16) {
    // SAFETY: forwarded from the caller; a prefetch reads nothing architecturally.
    unsafe {
        let b2 = b0.add(2 * 16 * NR * 2);
        for line in 0..32 {
            _mm_prefetch::<_MM_HINT_T0>(b2.add(line * 32).cast());
        }
    }
}

/// The four sum tiles into `sums` (32 rows of [`NR`], row-major).
///
/// # Safety
/// The tile configuration must be loaded.
#[inline(always)]
unsafe fn store_tiles(sums: &mut [f32; AMX_ROWS * NR]) {
    let s = sums.as_mut_ptr();
    // SAFETY: four 16 × 16 tiles at row stride NR floats, within `sums`.
    unsafe {
        std::arch::asm!(
            "tilestored [{s0} + {st}*1], tmm0",
            "tilestored [{s1} + {st}*1], tmm1",
            "tilestored [{s2} + {st}*1], tmm2",
            "tilestored [{s3} + {st}*1], tmm3",
            s0 = in(reg) s,
            s1 = in(reg) s.add(16),
            s2 = in(reg) s.add(16 * NR),
            s3 = in(reg) s.add(16 * NR + 16),
            st = in(reg) NR * 4,
            options(nostack)
        );
    }
}

/// A bf16 layer on AMX tiles (`tdpbf16ps`), with the same result layout as
/// [`hidden_layer`] / [`last_layer`] (`store`); `x` must hold `n` rows rounded up to
/// [`AMX_ROWS`] (the extra rows are computed and dropped).
///
/// # Safety
/// [`amx_available`] must be true.
unsafe fn amx_layer(w: &PackedBf16, x: &[u16], n: usize, store: Store<'_>, split: usize) {
    let p = panels(w.n_out);
    let lda = w.input_stride();
    assert!(x.len() >= n.div_ceil(AMX_ROWS) * AMX_ROWS * lda);
    assert!(w.pairs.is_multiple_of(16) && lda >= w.pairs * 2);
    let store = SendStore(store);
    split_panels(0, p, split, &|p0, p1| {
        let mut sums = [0.0f32; AMX_ROWS * NR];
        // SAFETY: the caller checked AMX; the asserts bound the tile loads (16 rows of 64
        // bytes from each base, within `x` and the panel); `store` is bounded by the
        // public entry points.
        unsafe {
            std::arch::asm!("ldtilecfg [{}]", in(reg) TILE_CONFIG.0.as_ptr(), options(nostack, readonly));
            let chunks = w.pairs / 16;
            for pi in p0..p1 {
                let panel = w.data[pi * w.pairs * NR * 2..].as_ptr();
                // A panel whose second 16 units are all padding (the last of 41 outputs,
                // say) skips their loads and products (they stay zero, as the product
                // with zero weights would leave them).
                let half = w.n_out - pi * NR <= 16;
                let mut i0 = 0;
                while i0 < n {
                    zero_sums();
                    let a = x[i0 * lda..].as_ptr();
                    let a_stride = lda * 2;
                    for c in 0..chunks {
                        let a0 = a.add(c * 32);
                        let a1 = a0.add(16 * lda);
                        let b0 = panel.add(c * 16 * NR * 2);
                        // The tiles two chunks ahead asked of the cache: the 32 input rows
                        // are 32 streams the prefetchers do not follow (28 -> 21 us a call
                        // of 128 rows × 1024 inputs × 41 outputs, in isolation).
                        if c + 2 < chunks {
                            let a2 = a0.add(64);
                            for r in 0..AMX_ROWS {
                                _mm_prefetch::<_MM_HINT_T0>(a2.add(r * lda).cast());
                            }
                            prefetch_chunk_after_next(b0);
                        }
                        chunk_products(a0, a1, a_stride, b0, half);
                    }
                    store_tiles(&mut sums);
                    let rows = (n - i0).min(AMX_ROWS);
                    store_sums(&sums, rows, w, pi, i0, store.get());
                    i0 += AMX_ROWS;
                }
            }
            std::arch::asm!("tilerelease", options(nostack, nomem));
        }
    });
}

/// A layer of at most two panels (64 outputs) on AMX tiles whose input rows are masked
/// copies of one vector: row `i` is `x ⊙ m_i`, `m_i`'s 32 bits of chunk `c` (inputs
/// `32c ..`) being `bits[i · chunks + c]` (`chunks = input_stride / 32` rounded down to
/// whole tiles; `bits` covers `n` rows rounded up to [`AMX_ROWS`], zero in the extra
/// rows). Each chunk's 32 rows are built by masked moves into a 2 KiB tile in L1 just
/// before they are loaded, instead of being written to memory as whole rows first (a
/// chunk of 128 sets × 1024 units is 256 KiB of rows, read back from L2 for each panel).
/// `out[i, :] = Σ_k (x ⊙ m_i)_k w[:, k] + bias`, f32, stride `ldo`; the same sums, in
/// the same order, as [`last_layer`] on the materialised rows.
///
/// # Safety
/// [`amx_available`] must be true.
#[target_feature(enable = "avx512f,avx512bw")]
pub(crate) unsafe fn amx_masked_layer(
    w: &PackedBf16,
    x: &[u16],
    bits: &[u32],
    n: usize,
    out: &mut [f32],
    ldo: usize,
) {
    let p = panels(w.n_out);
    let chunks = w.pairs / 16;
    let blocks = n.div_ceil(AMX_ROWS);
    assert!(p <= 2 && w.pairs.is_multiple_of(16) && x.len() >= chunks * 32);
    assert!(bits.len() >= blocks * AMX_ROWS * chunks);
    assert!(ldo >= p * NR && out.len() >= n * ldo);
    /// Two staging tiles of 32 rows × 32 values, used in turn.
    #[repr(C, align(64))]
    struct Stage([u16; 2 * AMX_ROWS * 32]);
    let mut stage = Stage([0; 2 * AMX_ROWS * 32]);
    let mut sums = [0.0f32; AMX_ROWS * NR];
    let store = Store::Linear {
        out: out.as_mut_ptr(),
        ldo,
    };
    // SAFETY: the caller checked AMX; the asserts bound the reads of `x`, `bits` and the
    // panels, the tile loads read the staging tiles and whole panel chunks, and the
    // stores write `n` rows of `out`.
    unsafe {
        std::arch::asm!("ldtilecfg [{}]", in(reg) TILE_CONFIG.0.as_ptr(), options(nostack, readonly));
        for block in 0..blocks {
            let i0 = block * AMX_ROWS;
            let row_bits = &bits[i0 * chunks..(i0 + AMX_ROWS) * chunks];
            for pi in 0..p {
                let panel = w.data[pi * w.pairs * NR * 2..].as_ptr();
                let half = w.n_out - pi * NR <= 16;
                zero_sums();
                for c in 0..chunks {
                    let a0 = stage.0[(c % 2) * AMX_ROWS * 32..].as_mut_ptr();
                    let v = _mm512_loadu_si512(x[c * 32..].as_ptr().cast());
                    for r in 0..AMX_ROWS {
                        let keep = row_bits[r * chunks + c];
                        _mm512_store_si512(a0.add(r * 32).cast(), _mm512_maskz_mov_epi16(keep, v));
                    }
                    let a1 = a0.add(16 * 32);
                    let b0 = panel.add(c * 16 * NR * 2);
                    if c + 2 < chunks {
                        prefetch_chunk_after_next(b0);
                    }
                    chunk_products(a0, a1, 64, b0, half);
                }
                store_tiles(&mut sums);
                store_sums(&sums, (n - i0).min(AMX_ROWS), w, pi, i0, store);
            }
        }
        std::arch::asm!("tilerelease", options(nostack, nomem));
    }
}

/// [`Store`] sent to the panel blocks' threads (they write disjoint columns).
#[derive(Clone, Copy)]
struct SendStore<'a>(Store<'a>);
// SAFETY: as `SendPtr`.
unsafe impl Send for SendStore<'_> {}
unsafe impl Sync for SendStore<'_> {}

impl<'a> SendStore<'a> {
    /// The store (a method, so that closures capture the wrapper, not its field).
    fn get(self) -> Store<'a> {
        self.0
    }
}

/// The epilogue of a block of AMX sums (`rows` of [`NR`], row-major) for panel `pi`, rows
/// `i0 ..`.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn store_sums(
    sums: &[f32; AMX_ROWS * NR],
    rows: usize,
    w: &PackedBf16,
    pi: usize,
    i0: usize,
    store: Store<'_>,
) {
    // SAFETY: the bias and scale are padded to whole panels; the callers bound `out`.
    unsafe {
        let bias = w.bias.as_ptr().add(pi * NR);
        let (b0, b1) = (_mm512_loadu_ps(bias), _mm512_loadu_ps(bias.add(16)));
        match store {
            Store::Hidden { scale, out, ldo } => {
                assert!(scale.len() >= (pi + 1) * NR);
                let sc = scale.as_ptr().add(pi * NR);
                let (s0, s1) = (_mm512_loadu_ps(sc), _mm512_loadu_ps(sc.add(16)));
                let zero = _mm512_setzero_ps();
                for r in 0..rows {
                    let z = sums.as_ptr().add(r * NR);
                    let z0 = _mm512_add_ps(_mm512_loadu_ps(z), b0);
                    let z1 = _mm512_add_ps(_mm512_loadu_ps(z.add(16)), b1);
                    let z0 = _mm512_mul_ps(_mm512_max_ps(z0, zero), s0);
                    let z1 = _mm512_mul_ps(_mm512_max_ps(z1, zero), s1);
                    let h = _mm512_cvtne2ps_pbh(z1, z0);
                    _mm512_storeu_si512(
                        out.add((i0 + r) * ldo + pi * NR).cast(),
                        std::mem::transmute::<__m512bh, __m512i>(h),
                    );
                }
            }
            Store::Linear { out, ldo } => {
                for r in 0..rows {
                    let z = sums.as_ptr().add(r * NR);
                    let o = out.add((i0 + r) * ldo + pi * NR);
                    _mm512_storeu_ps(o, _mm512_add_ps(_mm512_loadu_ps(z), b0));
                    _mm512_storeu_ps(o.add(16), _mm512_add_ps(_mm512_loadu_ps(z.add(16)), b1));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn bf(x: f32) -> f64 {
        f64::from(from_bf16(to_bf16(x)))
    }

    #[test]
    fn rounding_is_to_nearest_even() {
        let ulp = 2f32.powi(-7); // bf16's spacing in [1, 2)
        // Halfway cases go to the even mantissa; anything above halfway goes up.
        assert_eq!(from_bf16(to_bf16(1.0 + ulp / 2.0)), 1.0);
        assert_eq!(from_bf16(to_bf16(1.0 + 1.5 * ulp)), 1.0 + 2.0 * ulp);
        assert_eq!(
            from_bf16(to_bf16(1.0 + ulp / 2.0 + 2f32.powi(-20))),
            1.0 + ulp
        );
        assert_eq!(from_bf16(to_bf16(-3.0)), -3.0);
        assert_eq!(from_bf16(to_bf16(f32::INFINITY)), f32::INFINITY);
        assert!(from_bf16(to_bf16(f32::NAN)).is_nan());
        // The largest f32 rounds to infinity, as the hardware conversion does.
        assert_eq!(from_bf16(to_bf16(f32::MAX)), f32::INFINITY);
    }

    struct Case {
        n_in: usize,
        w: Vec<f32>,
        bias: Vec<f32>,
        scale: Vec<f32>,
        /// The layer input, rounded to bf16, row-major with the packed stride, rows
        /// rounded up to `AMX_ROWS`.
        x: Vec<u16>,
    }

    fn case(n: usize, n_in: usize, n_out: usize, seed: u64) -> Case {
        let mut rng = Rng::from_seed(seed);
        let sd = 1.0 / (n_in as f64).sqrt();
        let w = (0..n_out * n_in)
            .map(|_| (rng.normal() * sd) as f32)
            .collect();
        let bias = (0..n_out).map(|_| (rng.normal() * 0.1) as f32).collect();
        let mut scale = vec![0.0f32; panels(n_out) * NR];
        for s in &mut scale[..n_out] {
            *s = (2.0 * rng.uniform()) as f32;
        }
        let stride = input_stride(n_in);
        let mut x = vec![0u16; n.div_ceil(AMX_ROWS) * AMX_ROWS * stride];
        for i in 0..n {
            for k in 0..n_in {
                x[i * stride + k] = to_bf16((2.0 * rng.uniform() - 1.0) as f32);
            }
        }
        Case {
            n_in,
            w,
            bias,
            scale,
            x,
        }
    }

    impl Case {
        /// `Σ_k x[i, k] bf16(w[j, k])` in f64, and `Σ_k |x w|`.
        fn sums(&self, i: usize, j: usize) -> (f64, f64) {
            let stride = input_stride(self.n_in);
            let (mut s, mut a) = (0.0, 0.0);
            for k in 0..self.n_in {
                let t =
                    f64::from(from_bf16(self.x[i * stride + k])) * bf(self.w[j * self.n_in + k]);
                s += t;
                a += t.abs();
            }
            (s, a)
        }
    }

    fn paths() -> Vec<bool> {
        if amx_available() {
            vec![false, true]
        } else {
            eprintln!("AMX not available: only the AVX-512 BF16 path is tested");
            vec![false]
        }
    }

    #[test]
    fn bf16_layers_match_a_naive_product_of_the_rounded_values() {
        if !available() {
            eprintln!("skipped: this CPU has no AVX-512 BF16");
            return;
        }
        for (n, n_in, n_out, seed) in [(37, 70, 50, 1), (5, 32, 32, 2), (64, 1024, 41, 3)] {
            let c = case(n, n_in, n_out, seed);
            let w = PackedBf16::new(&c.w, &c.bias, n_out, n_in);
            let ldo = panels(n_out) * NR;
            for amx in paths() {
                let mut first: Option<(Vec<u16>, Vec<f32>)> = None;
                for split in [1, 3] {
                    let mut hidden = vec![0u16; n * ldo];
                    let mut linear = vec![0.0f32; n * ldo];
                    let st = Store::Hidden {
                        scale: &c.scale,
                        out: hidden.as_mut_ptr(),
                        ldo,
                    };
                    // SAFETY: the CPU was checked; the buffers hold `n` rows of whole
                    // panels and `x` rows rounded up to AMX_ROWS.
                    unsafe { bf16_layer(&w, &c.x, n, st, split, amx) };
                    let st = Store::Linear {
                        out: linear.as_mut_ptr(),
                        ldo,
                    };
                    // SAFETY: as above.
                    unsafe { bf16_layer(&w, &c.x, n, st, split, amx) };
                    for i in 0..n {
                        for j in 0..ldo {
                            let (h, l) = (from_bf16(hidden[i * ldo + j]), linear[i * ldo + j]);
                            if j >= n_out {
                                assert_eq!(h.to_bits(), 0, "padded unit {j} of row {i}");
                                continue;
                            }
                            let (s, a) = c.sums(i, j);
                            let z = s + f64::from(c.bias[j]);
                            let tol = 1e-5 * (a + 1.0);
                            assert!(
                                (f64::from(l) - z).abs() <= tol,
                                "linear [{i}, {j}] amx={amx}: {l} vs {z}"
                            );
                            let want = z.max(0.0) * f64::from(c.scale[j]);
                            let tol = 2f64.powi(-8) * want.abs() + 2.0 * tol;
                            assert!(
                                (f64::from(h) - want).abs() <= tol,
                                "hidden [{i}, {j}] amx={amx}: {h} vs {want}"
                            );
                        }
                    }
                    match &first {
                        None => first = Some((hidden, linear)),
                        Some((h0, l0)) => {
                            assert_eq!(h0, &hidden, "split {split} changed a bf16 output");
                            let bits =
                                |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                            assert_eq!(bits(l0), bits(&linear), "split {split} changed a sum");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn first_layer_matches_a_naive_f32_product() {
        if !available() {
            eprintln!("skipped: this CPU has no AVX-512 BF16");
            return;
        }
        let (n, n_in, n_out) = (29, 49, 70);
        let c = case(n, n_in, n_out, 7);
        let w = PackedF32::new(&c.w, &c.bias, n_out, n_in);
        let mut rng = Rng::from_seed(8);
        let x: Vec<f32> = (0..n * n_in).map(|_| rng.normal() as f32).collect();
        let ldo = panels(n_out) * NR;
        for k0 in [0, 41] {
            let mut out = vec![0u16; n * ldo];
            // SAFETY: the CPU was checked; `out` holds `n` rows of whole panels.
            unsafe { first_layer(&w, k0, &x, n, &w.bias, &c.scale, &mut out, ldo, 2) };
            for i in 0..n {
                for j in 0..n_out {
                    let (mut s, mut a) = (f64::from(c.bias[j]), 0.0);
                    for k in k0..n_in {
                        let t = f64::from(x[k * n + i]) * f64::from(c.w[j * n_in + k]);
                        s += t;
                        a += t.abs();
                    }
                    let want = s.max(0.0) * f64::from(c.scale[j]);
                    let got = f64::from(from_bf16(out[i * ldo + j]));
                    let tol = 2f64.powi(-8) * want.abs() + 1e-5 * (a + 1.0);
                    assert!(
                        (got - want).abs() <= tol,
                        "[{i}, {j}] k0={k0}: {got} vs {want}"
                    );
                }
            }
        }
    }
}

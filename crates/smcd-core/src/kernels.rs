//! Small vector kernels for the hot loops that are not general matrix products.
//!
//! Each is written so that the compiler vectorises it (fixed-width lane arrays for
//! reductions, in a fixed order so results never depend on the machine's vector width)
//! and runs under `pulp`'s runtime dispatch, which compiles the body for AVX2+FMA where
//! the CPU has it and falls back to baseline x86-64 otherwise.

const LANES: usize = 16;

/// `0/1` as f32 for every bit of a byte, least significant bit first.
static BYTE_BITS: [[f32; 8]; 256] = {
    let mut t = [[0.0f32; 8]; 256];
    let mut b = 0;
    while b < 256 {
        let mut i = 0;
        while i < 8 {
            t[b][i] = ((b >> i) & 1) as f32;
            i += 1;
        }
        b += 1;
    }
    t
};

#[inline(always)]
fn dispatch<R>(f: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(f)
}

/// Write bits `offset .. offset + out.len()` of `words` as 0.0/1.0 into `out`.
#[inline]
pub(crate) fn unpack_bits(words: &[u64], offset: usize, out: &mut [f32]) {
    let width = out.len();
    if offset % 8 == 0 {
        let bytes_start = offset / 8;
        let full = width / 8;
        for (i, o) in out[..full * 8].chunks_exact_mut(8).enumerate() {
            let byte_idx = bytes_start + i;
            let byte = (words[byte_idx / 8] >> ((byte_idx % 8) * 8)) as u8;
            o.copy_from_slice(&BYTE_BITS[byte as usize]);
        }
        for j in full * 8..width {
            let i = offset + j;
            out[j] = ((words[i >> 6] >> (i & 63)) & 1) as f32;
        }
    } else {
        for (j, o) in out.iter_mut().enumerate() {
            let i = offset + j;
            *o = ((words[i >> 6] >> (i & 63)) & 1) as f32;
        }
    }
}

/// `Σ a_i b_i` with `LANES` partial sums combined in a fixed order.
#[inline]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    dispatch(
        #[inline(always)]
        || dot_body(a, b),
    )
}

#[inline(always)]
fn dot_body(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f32; LANES];
    let mut ca = a.chunks_exact(LANES);
    let mut cb = b.chunks_exact(LANES);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for l in 0..LANES {
            acc[l] = x[l].mul_add(y[l], acc[l]);
        }
    }
    let mut tail = 0.0f32;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail = x.mul_add(*y, tail);
    }
    reduce(&acc) + tail
}

#[inline(always)]
fn reduce(acc: &[f32; LANES]) -> f32 {
    let mut s = [0.0f32; 8];
    for l in 0..8 {
        s[l] = acc[l] + acc[l + 8];
    }
    let s4 = [s[0] + s[4], s[1] + s[5], s[2] + s[6], s[3] + s[7]];
    (s4[0] + s4[2]) + (s4[1] + s4[3])
}

/// `out[c][o] = Σ_j w[o][j] · x[c][j]` for a row-major `rows × cols` matrix `w` and
/// `k ≤ 4` vectors stored one after another in `x` (`k × cols`); `out` is `k × rows`.
/// Reads each row of `w` once for all `k` vectors.
pub(crate) fn rows_dot(w: &[f32], rows: usize, cols: usize, x: &[f32], k: usize, out: &mut [f32]) {
    debug_assert!(k <= 4 && w.len() >= rows * cols && x.len() >= k * cols && out.len() >= k * rows);
    dispatch(
        #[inline(always)]
        || match k {
            1 => rows_dot_k::<1>(w, rows, cols, x, out),
            2 => rows_dot_k::<2>(w, rows, cols, x, out),
            3 => rows_dot_k::<3>(w, rows, cols, x, out),
            4 => rows_dot_k::<4>(w, rows, cols, x, out),
            _ => {}
        },
    )
}

#[inline(always)]
fn rows_dot_k<const K: usize>(w: &[f32], rows: usize, cols: usize, x: &[f32], out: &mut [f32]) {
    let full = cols / LANES * LANES;
    for o in 0..rows {
        let row = &w[o * cols..(o + 1) * cols];
        let mut acc = [[0.0f32; LANES]; K];
        let mut j = 0;
        while j < full {
            let r = &row[j..j + LANES];
            for (c, a) in acc.iter_mut().enumerate() {
                let xs = &x[c * cols + j..c * cols + j + LANES];
                for l in 0..LANES {
                    a[l] = r[l].mul_add(xs[l], a[l]);
                }
            }
            j += LANES;
        }
        for (c, a) in acc.iter().enumerate() {
            let mut tail = 0.0f32;
            for jj in full..cols {
                tail = row[jj].mul_add(x[c * cols + jj], tail);
            }
            out[c * rows + o] = reduce(a) + tail;
        }
    }
}

/// `col[j] = act(col[j] + bias[j]) · m[j] · scale` for ReLU, vectorised.
#[inline]
pub(crate) fn bias_relu_mask(col: &mut [f32], bias: &[f32], m: &[f32], scale: f32) {
    dispatch(
        #[inline(always)]
        || {
            for ((v, &b), &mj) in col.iter_mut().zip(bias).zip(m) {
                *v = (*v + b).max(0.0) * (mj * scale);
            }
        },
    )
}

/// `acc[j] += w · m[j]` over one 64-bit word's bits, for the MMSE accumulation.
#[inline(always)]
pub(crate) fn accumulate_word(acc: &mut [f64; 64], word: u64, w: f64) {
    for (b, a) in acc.iter_mut().enumerate() {
        *a += w * ((word >> b) & 1) as f64;
    }
}

/// Run `f` under the best available instruction set.
#[inline(always)]
pub(crate) fn with_simd<R>(f: impl FnOnce() -> R) -> R {
    dispatch(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unpack_matches_bit_tests() {
        let words = [0xDEAD_BEEF_0123_4567u64, 0x0F0F_F0F0_AAAA_5555];
        for offset in [0, 3, 8, 61, 64] {
            for width in [1, 7, 8, 9, 40, 64] {
                if offset + width > 128 {
                    continue;
                }
                let mut out = vec![9.0; width];
                unpack_bits(&words, offset, &mut out);
                for (j, &v) in out.iter().enumerate() {
                    let i = offset + j;
                    assert_eq!(
                        v,
                        ((words[i / 64] >> (i % 64)) & 1) as f32,
                        "offset {offset} width {width} j {j}"
                    );
                }
            }
        }
    }

    #[test]
    fn rows_dot_matches_naive() {
        for (rows, cols) in [(3, 5), (17, 33), (8, 64), (2, 100)] {
            let w: Vec<f32> = (0..rows * cols)
                .map(|i| ((i * 37 % 19) as f32 - 9.0) / 7.0)
                .collect();
            for k in 1..=4 {
                let x: Vec<f32> = (0..k * cols)
                    .map(|i| ((i * 11 % 23) as f32 - 11.0) / 5.0)
                    .collect();
                let mut out = vec![0.0; k * rows];
                rows_dot(&w, rows, cols, &x, k, &mut out);
                for c in 0..k {
                    for o in 0..rows {
                        let e: f64 = (0..cols)
                            .map(|j| f64::from(w[o * cols + j]) * f64::from(x[c * cols + j]))
                            .sum();
                        let g = f64::from(out[c * rows + o]);
                        assert!(
                            (g - e).abs() <= 1e-4 * (1.0 + e.abs()),
                            "{rows}x{cols} k{k}: {g} vs {e}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn dot_matches_naive() {
        for n in [0, 1, 15, 16, 17, 100] {
            let a: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
            let e: f64 = a
                .iter()
                .zip(&b)
                .map(|(x, y)| f64::from(*x) * f64::from(*y))
                .sum();
            assert!((f64::from(dot(&a, &b)) - e).abs() < 1e-5 * (1.0 + e.abs()));
        }
    }
}

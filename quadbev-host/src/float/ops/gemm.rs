//! The f32 matrix product behind Conv2d, ConvTranspose2d and Linear:
//! `C[M][N] = bias[m] + A[M][K] * B[K][N]`, with B packed into column panels of [`NR`] so the
//! inner loop reads both operands contiguously, K blocked by [`KC`] so a panel block stays in
//! L1, a 4 x 16 register tile, and the rows of C split over threads.

/// Columns per packed panel.
pub const NR: usize = 16;
/// Rows per register tile.
const MR: usize = 4;
/// K block.
const KC: usize = 256;

/// B packed for [`gemm`]: `panels = ceil(n / NR)`, panel p holds `B[k][p*NR + j]` at
/// `p * k * NR + k_index * NR + j`, zero beyond column n.
pub struct Packed {
    /// Rows (the K of the product).
    pub k: usize,
    /// Columns.
    pub n: usize,
    /// The panels.
    pub data: Vec<f32>,
}

impl Packed {
    /// A zeroed packing of a K x N matrix.
    pub fn zeros(k: usize, n: usize) -> Self {
        Packed {
            k,
            n,
            data: vec![0.0; n.div_ceil(NR) * NR * k],
        }
    }

    /// Packs a row-major K x N matrix.
    pub fn from_rows(b: &[f32], k: usize, n: usize) -> Self {
        let mut p = Self::zeros(k, n);
        p.fill_from_rows(b);
        p
    }

    /// Re-packs a row-major K x N matrix into this packing (same K and N).
    pub fn fill_from_rows(&mut self, b: &[f32]) {
        let (k, n) = (self.k, self.n);
        let full = n / NR;
        for kk in 0..k {
            let row = &b[kk * n..(kk + 1) * n];
            for p in 0..full {
                let dst = p * k * NR + kk * NR;
                self.data[dst..dst + NR].copy_from_slice(&row[p * NR..(p + 1) * NR]);
            }
            if full * NR < n {
                let dst = full * k * NR + kk * NR;
                let rest = n - full * NR;
                self.data[dst..dst + rest].copy_from_slice(&row[full * NR..]);
                self.data[dst + rest..dst + NR].fill(0.0);
            }
        }
    }

    /// Index of element (k, j).
    #[inline]
    pub fn index(&self, kk: usize, j: usize) -> usize {
        (j / NR) * self.k * NR + kk * NR + j % NR
    }
}

/// Worker threads for a product of `work` multiply-accumulates.
pub fn threads_for(work: usize) -> usize {
    if work < 1 << 22 {
        1
    } else {
        std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(8)
    }
}

/// [`gemm`] on the calling thread only (for callers that parallelize outside).
pub fn gemm_single(a: &[f32], m: usize, bias: Option<&[f32]>, b: &Packed, c: &mut [f32]) {
    gemm_rows(a, 0, m, bias, b, c);
}

/// `c[m][n] = bias[m] + sum_k a[m][k] * b[k][n]` for `c` of `m` rows of `b.n` columns.
pub fn gemm(a: &[f32], m: usize, bias: Option<&[f32]>, b: &Packed, c: &mut [f32]) {
    let (k, n) = (b.k, b.n);
    debug_assert_eq!(a.len(), m * k);
    debug_assert_eq!(c.len(), m * n);
    let threads = threads_for(m * k * n);
    if threads <= 1 || m < 2 * MR {
        gemm_rows(a, 0, m, bias, b, c);
        return;
    }
    let rows_per = m.div_ceil(threads).div_ceil(MR) * MR;
    std::thread::scope(|s| {
        for (t, chunk) in c.chunks_mut(rows_per * n).enumerate() {
            let r0 = t * rows_per;
            let rows = chunk.len() / n;
            s.spawn(move || gemm_rows(a, r0, rows, bias, b, chunk));
        }
    });
}

/// Rows `r0 .. r0 + rows` of the product into `c` (those rows only), with AVX2 + FMA when the
/// CPU has them (about 2x faster on the paper preset), else the portable path.
fn gemm_rows(a: &[f32], r0: usize, rows: usize, bias: Option<&[f32]>, b: &Packed, c: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // Safety: the CPU supports AVX2 and FMA (checked just above), the only requirement
            // of the target-feature function; its body is the same safe code as the portable path.
            unsafe { gemm_rows_avx2(a, r0, rows, bias, b, c) };
            return;
        }
    }
    gemm_rows_body::<false>(a, r0, rows, bias, b, c);
}

/// The portable path (also used by the tests to check the AVX2 one).
pub fn gemm_portable(a: &[f32], m: usize, bias: Option<&[f32]>, b: &Packed, c: &mut [f32]) {
    gemm_rows_body::<false>(a, 0, m, bias, b, c);
}

/// The AVX2 + FMA path: the same loops as [`gemm_rows_body`] with the full 4 x 16 tile done by
/// [`tile_4x16_fma`]; edge tiles use the portable code.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn gemm_rows_avx2(
    a: &[f32],
    r0: usize,
    rows: usize,
    bias: Option<&[f32]>,
    b: &Packed,
    c: &mut [f32],
) {
    let (k, n) = (b.k, b.n);
    for (p, panel) in b.data.chunks_exact(k * NR).enumerate() {
        let j0 = p * NR;
        let cols = NR.min(n - j0);
        let mut kb = 0;
        while kb < k {
            let ke = (kb + KC).min(k);
            let pb = &panel[kb * NR..ke * NR];
            let mut i = 0;
            while i < rows {
                let mr = MR.min(rows - i);
                let mut acc = [[0.0f32; NR]; MR];
                for (r, accr) in acc.iter_mut().enumerate().take(mr) {
                    if kb == 0 {
                        let v = bias.map_or(0.0, |bv| bv[r0 + i + r]);
                        *accr = [v; NR];
                    } else {
                        accr[..cols].copy_from_slice(&c[(i + r) * n + j0..(i + r) * n + j0 + cols]);
                    }
                }
                if mr == MR {
                    let rows4 = [
                        &a[(r0 + i) * k + kb..(r0 + i) * k + ke],
                        &a[(r0 + i + 1) * k + kb..(r0 + i + 1) * k + ke],
                        &a[(r0 + i + 2) * k + kb..(r0 + i + 2) * k + ke],
                        &a[(r0 + i + 3) * k + kb..(r0 + i + 3) * k + ke],
                    ];
                    tile_4x16_fma(rows4, pb, &mut acc);
                } else {
                    for (r, accr) in acc.iter_mut().enumerate().take(mr) {
                        let ar = &a[(r0 + i + r) * k + kb..(r0 + i + r) * k + ke];
                        for (bv, &x) in pb.chunks_exact(NR).zip(ar) {
                            for j in 0..NR {
                                accr[j] = x.mul_add(bv[j], accr[j]);
                            }
                        }
                    }
                }
                for (r, accr) in acc.iter().enumerate().take(mr) {
                    c[(i + r) * n + j0..(i + r) * n + j0 + cols].copy_from_slice(&accr[..cols]);
                }
                i += MR;
            }
            kb = ke;
        }
    }
}

/// `acc[r][j] += sum_k a[r][k] * pb[k * 16 + j]` in eight 256-bit FMA accumulators.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn tile_4x16_fma(a: [&[f32]; 4], pb: &[f32], acc: &mut [[f32; NR]; MR]) {
    use std::arch::x86_64::*;
    let len = a
        .iter()
        .map(|r| r.len())
        .min()
        .unwrap_or(0)
        .min(pb.len() / NR);
    // Safety: every pointer read or written below is into a 16-float array (`acc[r]`) or a
    // 16-float chunk of `pb` (`kk < len <= pb.len() / 16`), at offsets 0 and 8, each 8 floats
    // long, and `a[r][kk]` has `kk < len <= a[r].len()`: all in bounds. Unaligned loads and stores are used, so alignment does not matter.
    unsafe {
        let mut c = [[_mm256_setzero_ps(); 2]; MR];
        for r in 0..MR {
            c[r][0] = _mm256_loadu_ps(acc[r].as_ptr());
            c[r][1] = _mm256_loadu_ps(acc[r].as_ptr().add(8));
        }
        for kk in 0..len {
            let bp = pb.as_ptr().add(kk * NR);
            let b0 = _mm256_loadu_ps(bp);
            let b1 = _mm256_loadu_ps(bp.add(8));
            for r in 0..MR {
                let x = _mm256_set1_ps(*a[r].get_unchecked(kk));
                c[r][0] = _mm256_fmadd_ps(x, b0, c[r][0]);
                c[r][1] = _mm256_fmadd_ps(x, b1, c[r][1]);
            }
        }
        for r in 0..MR {
            _mm256_storeu_ps(acc[r].as_mut_ptr(), c[r][0]);
            _mm256_storeu_ps(acc[r].as_mut_ptr().add(8), c[r][1]);
        }
    }
}

/// `acc + x * y`, fused when `FMA` (only instantiated where the CPU has FMA).
#[inline(always)]
fn madd<const FMA: bool>(acc: f32, x: f32, y: f32) -> f32 {
    if FMA {
        x.mul_add(y, acc)
    } else {
        acc + x * y
    }
}

#[inline(always)]
fn gemm_rows_body<const FMA: bool>(
    a: &[f32],
    r0: usize,
    rows: usize,
    bias: Option<&[f32]>,
    b: &Packed,
    c: &mut [f32],
) {
    let (k, n) = (b.k, b.n);
    for (p, panel) in b.data.chunks_exact(k * NR).enumerate() {
        let j0 = p * NR;
        let cols = NR.min(n - j0);
        let mut kb = 0;
        while kb < k {
            let ke = (kb + KC).min(k);
            let pb = &panel[kb * NR..ke * NR];
            let mut i = 0;
            while i < rows {
                let mr = MR.min(rows - i);
                let mut acc = [[0.0f32; NR]; MR];
                for (r, accr) in acc.iter_mut().enumerate().take(mr) {
                    if kb == 0 {
                        let v = bias.map_or(0.0, |bv| bv[r0 + i + r]);
                        *accr = [v; NR];
                    } else {
                        accr[..cols].copy_from_slice(&c[(i + r) * n + j0..(i + r) * n + j0 + cols]);
                    }
                }
                if mr == MR {
                    let a0 = &a[(r0 + i) * k + kb..(r0 + i) * k + ke];
                    let a1 = &a[(r0 + i + 1) * k + kb..(r0 + i + 1) * k + ke];
                    let a2 = &a[(r0 + i + 2) * k + kb..(r0 + i + 2) * k + ke];
                    let a3 = &a[(r0 + i + 3) * k + kb..(r0 + i + 3) * k + ke];
                    let [c0, c1, c2, c3] = &mut acc;
                    for ((((bv, &x0), &x1), &x2), &x3) in
                        pb.chunks_exact(NR).zip(a0).zip(a1).zip(a2).zip(a3)
                    {
                        for j in 0..NR {
                            c0[j] = madd::<FMA>(c0[j], x0, bv[j]);
                            c1[j] = madd::<FMA>(c1[j], x1, bv[j]);
                            c2[j] = madd::<FMA>(c2[j], x2, bv[j]);
                            c3[j] = madd::<FMA>(c3[j], x3, bv[j]);
                        }
                    }
                } else {
                    for (r, accr) in acc.iter_mut().enumerate().take(mr) {
                        let ar = &a[(r0 + i + r) * k + kb..(r0 + i + r) * k + ke];
                        for (bv, &x) in pb.chunks_exact(NR).zip(ar) {
                            for j in 0..NR {
                                accr[j] = madd::<FMA>(accr[j], x, bv[j]);
                            }
                        }
                    }
                }
                for (r, accr) in acc.iter().enumerate().take(mr) {
                    c[(i + r) * n + j0..(i + r) * n + j0 + cols].copy_from_slice(&accr[..cols]);
                }
                i += MR;
            }
            kb = ke;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_triple_loop_on_odd_sizes() {
        for &(m, k, n) in &[
            (1, 1, 1),
            (5, 3, 17),
            (9, 300, 33),
            (64, 700, 40),
            (130, 70, 200),
            (258, 300, 100),
        ] {
            let a: Vec<f32> = (0..m * k)
                .map(|i| ((i * 7 % 13) as f32 - 6.0) * 0.25)
                .collect();
            let b: Vec<f32> = (0..k * n)
                .map(|i| ((i * 5 % 11) as f32 - 5.0) * 0.5)
                .collect();
            let bias: Vec<f32> = (0..m).map(|i| i as f32).collect();
            let mut c = vec![f32::NAN; m * n];
            let packed = Packed::from_rows(&b, k, n);
            gemm(&a, m, Some(&bias), &packed, &mut c);
            let mut portable = vec![f32::NAN; m * n];
            gemm_portable(&a, m, Some(&bias), &packed, &mut portable);
            assert_eq!(c, portable, "fast and portable paths differ (exact data)");
            for i in 0..m {
                for j in 0..n {
                    // Small integers times quarters: exact in f32 in any order.
                    let want: f32 =
                        bias[i] + (0..k).map(|kk| a[i * k + kk] * b[kk * n + j]).sum::<f32>();
                    assert_eq!(c[i * n + j], want, "m{m} k{k} n{n} at ({i},{j})");
                }
            }
        }
    }
}

#[cfg(test)]
mod speed {
    use super::*;

    /// `cargo test --release -p quadbev-host --lib gemm_speed -- --ignored --nocapture`
    #[test]
    #[ignore = "timing"]
    fn gemm_speed() {
        let (m, k, n) = (256, 2304, 704);
        let a = vec![0.5f32; m * k];
        let b = Packed::from_rows(&vec![0.25f32; k * n], k, n);
        let mut c = vec![0.0; m * n];
        for _ in 0..2 {
            let t = std::time::Instant::now();
            gemm_rows(&a, 0, m, None, &b, &mut c);
            let fast = t.elapsed().as_secs_f64();
            let t = std::time::Instant::now();
            gemm_portable(&a, m, None, &b, &mut c);
            let port = t.elapsed().as_secs_f64();
            let g = (m * k * n) as f64 / 1e9;
            println!(
                "one thread: dispatched {:.2} GMAC/s, portable {:.2} GMAC/s",
                g / fast,
                g / port
            );
        }
    }
}

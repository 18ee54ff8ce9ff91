//! The sample's Gram update `FᵀF` through bf16 products where the processor has them
//! (AVX-512 BF16: AMD Zen 4 and later, Intel Cooper Lake and Sapphire Rapids and later).
//!
//! `VDPBF16PS` multiplies pairs of bf16 values and adds both products to f32 accumulators: 32
//! multiply-adds per instruction where an f32 FMA does 16, at the same rate. Measured on this
//! project's machine (one core, 24 independent accumulators): 112–121 GFLOP/s against 56–61
//! for f32 FMAs. A 16 × 16 register tile over bf16 pairs of rows ([`syrk_lower`]) computes the
//! Gram of a batch of the default scene's shape (its 1638 fitted rows of a 2048-row batch on
//! 3585 lit lights; timed on synthetic rows) in 0.076–0.10 s against 0.14–0.16 s for faer's
//! f32 triangular product, on two threads, packing included.
//!
//! Rounding the rows to bf16 (8 significant bits) perturbs each entry by up to 2⁻⁹ of itself,
//! but the Gram sums 10⁴ such products per entry with errors of both signs: on the default
//! scene (256², R = 32, numpy on its dense dump) the basis from the bf16-rounded rows' Gram
//! held the same energy of the true rows as the f64 one, 0.5002 against 0.4999 of ε² left in
//! the sample at N = 733 and 0.6577 against 0.6574 on the held-out rows, with N = 734 against
//! 733 chosen on each Gram's own trace. The trace itself is not the rows' energy: rounding to
//! nearest was biased upwards on those entries (10⁻⁴ of `‖F‖²`, under a tenth of the default
//! tolerance's tail), so N is chosen on the energy of the rounded rows, the trace of the Gram
//! the Ritz values come from (see `BasisCache::choose`). Every loss the model reports is still
//! computed from the rows themselves.

/// The bf16 Gram route serves where the basis may leave at least this fraction of the
/// sample's energy, `1 − energy` (the default tolerance 0.05 leaves 1.25·10⁻³): on the default
/// scene the bf16 rounding of the rows moved the Gram's trace by 10⁻⁴ of itself, under a
/// tenth of that tail, and the basis's captured energy by 6·10⁻⁴ of the tail (0.5002 against
/// 0.4999 of ε² left in the sample). Tighter tolerances keep the f32 route.
///
/// (The same products for the tile pass's projection `X̃ = T V` were tried and not kept: they
/// halved its time, but the model grew, +4.1 % multiply-adds per pixel on the default scene
/// at 128², R = 16 and +0.8 % on TransmissionTest (−0.5 % on the default scene at 256²,
/// R = 32). The likely cause, not measured: their rounding, about 2⁻⁹ of each entry of `T`
/// and `V`, adds noise to each row of `X̃` in proportion to its energy, which on the
/// brightest pixels is a sizeable part of their share of the budget.)
pub(crate) const MIN_TAIL: f64 = 1e-3;

/// Whether the bf16 route serves a basis that leaves `tail` of the energy (see
/// [`MIN_TAIL`]) on this processor.
pub(crate) fn serves(tail: f64) -> bool {
    tail >= MIN_TAIL && available()
}

/// Whether this processor runs the bf16 route (checked once).
pub(crate) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static AVAILABLE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *AVAILABLE.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512bf16")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Columns per panel and register tile: the lanes of one 512-bit register of f32.
const LANES: usize = 16;

/// `f32` to bf16, rounding to nearest even (the entries are finite).
fn to_bf16(x: f32) -> u32 {
    let u = x.to_bits();
    (u + 0x7FFF + ((u >> 16) & 1)) >> 16
}

/// Pairs of rows per segment of a panel whose zero words are skipped as a whole (see
/// [`syrk_lower`]): 32 rows. Lights below a pixel's horizon or in shadow give exact zeros: on
/// a 2048-row batch of the default scene (256², R = 32; numpy on its dense dump, rows in their
/// own order) the tile products then visit 0.816 of the pairs of rows they would (0.823 with
/// segments of 64 rows, 0.735 with the rows sorted by which lights they reach, not done: it
/// would change the order of the sums). Timed on one batch of the dump (its 1638 fitted rows
/// on 3567 lights, 0.851 of the pairs visited), 30 alternating calls each: on one thread a
/// median of 0.185 s against 0.212 s without the skipping (fastest 0.113 against 0.153); on
/// two threads the medians were within the noise (0.100 against 0.101 s). The model is the
/// same to the bit.
const SEGMENT: usize = 16;

/// The rows of `f` (`k × w`, row-major) as bf16 pairs in panels of [`LANES`] columns: panel
/// `q` holds, for each pair of rows `t` (rows `2t` and `2t + 1`, the last one alone when `k`
/// is odd), one 32-bit word per column `16q + i` with row `2t` in its low half and row
/// `2t + 1` in its high half, the panel's pairs one after another, into `out` (resized; a
/// buffer reused from call to call is not faulted in again). Columns past `w` and the
/// missing row of an odd `k` are zero. Into `lit`, one flag per [`SEGMENT`] of each panel's
/// pairs (panel by panel): whether any of its words is not zero. Returns the pairs.
fn pack(f: &[f32], k: usize, w: usize, out: &mut Vec<u32>, lit: &mut Vec<bool>) -> usize {
    use rayon::prelude::*;
    let pairs = k.div_ceil(2);
    let panels = w.div_ceil(LANES);
    let segments = pairs.div_ceil(SEGMENT);
    out.clear();
    out.resize(panels * pairs * LANES, 0);
    lit.clear();
    lit.resize(panels * segments, false);
    out.par_chunks_mut(pairs * LANES)
        .zip(lit.par_chunks_mut(segments))
        .enumerate()
        .for_each(|(q, (panel, lit))| {
            let c0 = q * LANES;
            let cw = LANES.min(w - c0);
            for (t, dst) in panel.chunks_exact_mut(LANES).enumerate() {
                let r0 = &f[2 * t * w + c0..2 * t * w + c0 + cw];
                if 2 * t + 1 < k {
                    let r1 = &f[(2 * t + 1) * w + c0..(2 * t + 1) * w + c0 + cw];
                    for ((d, &a), &b) in dst.iter_mut().zip(r0).zip(r1) {
                        *d = to_bf16(a) | (to_bf16(b) << 16);
                    }
                } else {
                    for (d, &a) in dst.iter_mut().zip(r0) {
                        *d = to_bf16(a);
                    }
                }
                // (A word is zero only where both entries round to zero: the rows' entries
                // are scaled so that none is subnormal, and their signs are kept.)
                lit[t / SEGMENT] |= dst.iter().any(|&d| d & 0x7FFF_7FFF != 0);
            }
        });
    pairs
}

/// The runs of pairs `[start, end)` that the tile product of two panels with segment flags
/// `a` and `b` (see [`pack`]) must visit, in order, into `out`: the segments lit in both,
/// consecutive ones merged. Every skipped pair holds a zero word in one of the panels, whose
/// products add exact zeros: the sum is the same, to the bit.
fn common_runs(a: &[bool], b: &[bool], pairs: usize, out: &mut Vec<(usize, usize)>) {
    out.clear();
    for s in (0..a.len().min(b.len())).filter(|&s| a[s] && b[s]) {
        let (lo, hi) = (s * SEGMENT, ((s + 1) * SEGMENT).min(pairs));
        match out.last_mut() {
            Some(last) if last.1 == lo => last.1 = hi,
            _ => out.push((lo, hi)),
        }
    }
}

/// The lower triangle of `FᵀF` for the rows `f` (`k × w`, row-major f32, scaled so that no
/// product leaves the normal range) rounded to bf16, in f32, into `part` (`w × w`,
/// column-major; entries above the diagonal are left as they were or overwritten). Each
/// entry sums its `k` products in f32 over pairs of rows, in row order, skipping the
/// [`SEGMENT`]s of pairs that are zero in either of its two panels (exact: they add zeros).
/// Parallel over panels of 16 output columns. `packed` holds the rows as bf16 pairs (its
/// contents do not matter).
///
/// Only call where [`available`] is true.
pub(crate) fn syrk_lower(f: &[f32], k: usize, w: usize, part: &mut [f32], packed: &mut Vec<u32>) {
    syrk_lower_skipping(f, k, w, part, packed, true);
}

/// [`syrk_lower`], with the zero segments skipped only where `skip` (the tests compare both).
fn syrk_lower_skipping(
    f: &[f32],
    k: usize,
    w: usize,
    part: &mut [f32],
    packed: &mut Vec<u32>,
    skip: bool,
) {
    use rayon::prelude::*;
    assert!(available(), "the bf16 route needs AVX-512 BF16");
    assert_eq!(f.len(), k * w);
    assert!(part.len() >= w * w);
    if k == 0 || w == 0 {
        for j in 0..w {
            part[j * w + j..(j + 1) * w].fill(0.0);
        }
        return;
    }
    let mut lit = Vec::new();
    let pairs = pack(f, k, w, packed, &mut lit);
    let (packed, lit) = (&packed[..], &lit[..]);
    let panels = w.div_ceil(LANES);
    let segments = pairs.div_ceil(SEGMENT);
    let panel = |q: usize| &packed[q * pairs * LANES..(q + 1) * pairs * LANES];
    let flags = |q: usize| &lit[q * segments..(q + 1) * segments];
    part[..w * w]
        .par_chunks_mut(LANES * w)
        .enumerate()
        .for_each(|(jp, cols)| {
            let mut tile = [0.0f32; LANES * LANES];
            let mut runs = Vec::with_capacity(segments);
            let b = panel(jp);
            let cols_here = LANES.min(w - jp * LANES);
            for ip in jp..panels {
                if skip {
                    common_runs(flags(ip), flags(jp), pairs, &mut runs);
                } else {
                    runs.clear();
                    runs.push((0, pairs));
                }
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `available()` (asserted above) says the processor has AVX-512F and
                // AVX-512 BF16, the features the kernel is compiled for.
                unsafe {
                    tile_kernel(panel(ip), b, &runs, &mut tile)
                };
                let r0 = ip * LANES;
                let rows_here = LANES.min(w - r0);
                for jj in 0..cols_here {
                    cols[jj * w + r0..jj * w + r0 + rows_here]
                        .copy_from_slice(&tile[jj * LANES..jj * LANES + rows_here]);
                }
            }
        });
}

/// `tile[jj · 16 + ii] = Σ_t a[t][ii] · b[t][jj]` over the bf16 pairs `t` of two panels (see
/// [`pack`]) in the ascending runs `[start, end)` of `runs`, in order: sixteen 512-bit
/// accumulators, one per column of `b`, each holding sixteen rows of `a`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16")]
fn tile_kernel(a: &[u32], b: &[u32], runs: &[(usize, usize)], tile: &mut [f32; LANES * LANES]) {
    use std::arch::x86_64::{
        __m512bh, _mm512_dpbf16_ps, _mm512_loadu_si512, _mm512_set1_epi32, _mm512_setzero_ps,
        _mm512_storeu_ps,
    };
    let pairs = runs.iter().map(|r| r.1).max().unwrap_or(0);
    assert!(a.len() >= pairs * LANES && b.len() >= pairs * LANES);
    let mut acc = [_mm512_setzero_ps(); LANES];
    for &(lo, hi) in runs {
        for t in lo..hi {
            // SAFETY: `a[t·16 .. t·16 + 16]` is in bounds (asserted above for every run's
            // end); the load is unaligned.
            let av = unsafe { _mm512_loadu_si512(a.as_ptr().add(t * LANES).cast()) };
            // SAFETY: 32-bit lanes holding bf16 pairs are what `__m512bh` is.
            let av: __m512bh = unsafe { std::mem::transmute(av) };
            let bt = &b[t * LANES..(t + 1) * LANES];
            for (acc, &bj) in acc.iter_mut().zip(bt) {
                // SAFETY: as for `av`.
                let bv: __m512bh = unsafe { std::mem::transmute(_mm512_set1_epi32(bj as i32)) };
                *acc = _mm512_dpbf16_ps(*acc, av, bv);
            }
        }
    }
    for (jj, acc) in acc.iter().enumerate() {
        // SAFETY: `tile` has 256 entries; column `jj` is `tile[16 jj .. 16 jj + 16]`.
        unsafe { _mm512_storeu_ps(tile.as_mut_ptr().add(jj * LANES), *acc) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// Whether the kernel can run here; says so where it cannot (the f32 route then serves).
    fn here() -> bool {
        if !available() {
            eprintln!("no AVX-512 BF16 on this processor: the f32 route serves");
        }
        available()
    }

    /// The bf16 Gram is the exact Gram of the bf16-rounded rows up to its f32 sums: for odd
    /// and even row counts, widths that are not a multiple of 16 (a partial last panel) and
    /// entries spanning 10⁻⁶ to 1, its whole lower triangle within the bound of a recursive
    /// f32 sum of positive terms, `k · 2⁻²⁴` of each entry (the products themselves are exact).
    #[test]
    fn the_bf16_gram_is_the_gram_of_the_rounded_rows() {
        if !here() {
            return;
        }
        let mut rng = Pcg64::seed_from_u64(4);
        for (k, w) in [(1usize, 1usize), (7, 5), (64, 16), (131, 37), (400, 100)] {
            let f: Vec<f32> = (0..k * w)
                .map(|_| rng.random_range(0.5f32..1.0) * 10f32.powf(rng.random_range(-6.0..0.0)))
                .collect();
            let mut part = vec![f32::NAN; w * w];
            syrk_lower(&f, k, w, &mut part, &mut Vec::new());
            let r: Vec<f64> = f
                .iter()
                .map(|&x| f32::from_bits(to_bf16(x) << 16) as f64)
                .collect();
            for j in 0..w {
                for i in j..w {
                    let want: f64 = (0..k).map(|t| r[t * w + i] * r[t * w + j]).sum();
                    let got = part[j * w + i] as f64;
                    assert!(
                        (got - want).abs() <= k as f64 * 2f64.powi(-24) * want,
                        "({i}, {j}) of {k} × {w}: {got} against {want}"
                    );
                }
            }
        }
    }

    /// Skipping the segments of pairs that are zero in either panel changes no bit of the Gram:
    /// rows whose panels are zero in runs that start and end inside segments, across segment
    /// boundaries and over whole segments, a segment lit in odd rows only, an odd row count (a
    /// last pair of one row), a partial last panel, negative entries and negative zeros; and a
    /// batch that reaches no light in some panels at all. Also checks that some segments were
    /// skipped.
    #[test]
    fn skipping_zero_segments_changes_no_bit() {
        if !here() {
            return;
        }
        let mut rng = Pcg64::seed_from_u64(11);
        for (k, w) in [(5usize, 20usize), (97, 37), (301, 70), (1000, 129)] {
            let mut f = vec![0.0f32; k * w];
            for r in 0..k {
                for c in 0..w {
                    let panel = c / LANES;
                    // Panel 1 is lit only in rows 40..90 and 250..260; panel 2 only in the odd
                    // rows of 64..96 (one segment whose pairs are lit in their second row
                    // alone); panel 3 never; every other panel in rows whose band of 23
                    // differs from the panel's parity.
                    let lit = match panel {
                        1 => (40..90).contains(&r) || (250..260).contains(&r),
                        2 => !r.is_multiple_of(2) && (64..96).contains(&r),
                        3 => false,
                        _ => (r / 23 + panel).is_multiple_of(2),
                    };
                    f[r * w + c] = if lit {
                        rng.random_range(-1.0f32..1.0) * 10f32.powf(rng.random_range(-6.0..0.0))
                    } else if rng.random_range(0..4) == 0 {
                        -0.0
                    } else {
                        0.0
                    };
                }
            }
            let mut skipped = vec![f32::NAN; w * w];
            let mut full = vec![f32::NAN; w * w];
            syrk_lower_skipping(&f, k, w, &mut skipped, &mut Vec::new(), true);
            syrk_lower_skipping(&f, k, w, &mut full, &mut Vec::new(), false);
            for j in 0..w {
                for i in j..w {
                    let (a, b) = (skipped[j * w + i], full[j * w + i]);
                    assert_eq!(
                        a.to_bits(),
                        b.to_bits(),
                        "({i}, {j}) of {k} × {w}: {a} against {b}"
                    );
                }
            }
            let (mut packed, mut lit) = (Vec::new(), Vec::new());
            pack(&f, k, w, &mut packed, &mut lit);
            assert!(
                k < 2 * SEGMENT || lit.iter().any(|&x| !x),
                "{k} × {w}: nothing skipped"
            );
        }
        // Every flag of an all-zero batch is clear, and its Gram is zero.
        let (mut packed, mut lit) = (Vec::new(), Vec::new());
        pack(&[0.0; 64 * 40], 64, 40, &mut packed, &mut lit);
        assert!(lit.iter().all(|&x| !x));
        let mut part = vec![f32::NAN; 40 * 40];
        syrk_lower(&[0.0; 64 * 40], 64, 40, &mut part, &mut Vec::new());
        assert!((0..40).all(|j| (j..40).all(|i| part[j * 40 + i] == 0.0)));
    }

    /// Rounding to bf16 is to nearest, ties to even, in the bits the kernel multiplies.
    #[test]
    fn bf16_rounding_is_to_nearest_even() {
        let up = f32::from_bits(0x3F80_8001); // just above the midpoint between two bf16
        assert_eq!(to_bf16(up), 0x3F81);
        let tie_even = f32::from_bits(0x3F80_8000); // midpoint, even below
        assert_eq!(to_bf16(tie_even), 0x3F80);
        let tie_odd = f32::from_bits(0x3F81_8000); // midpoint, odd below
        assert_eq!(to_bf16(tie_odd), 0x3F82);
        assert_eq!(to_bf16(1.0), 0x3F80);
    }
}

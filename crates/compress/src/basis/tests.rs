//! The cache as a whole: its held-out loss estimate, its f32 operator with the held-out rows,
//! and its row cap.

use faer::Mat;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use super::*;
use crate::test_matrices::dense;

/// The held-out loss estimate is the loss of the held-out rows themselves, scaled to every
/// row: on a low-rank scene with noise, and zero to rounding on an exact low-rank fit; the
/// held-out rows are those the sample holds out, in sampling order.
#[test]
fn the_held_out_loss_estimate_is_the_held_out_rows_loss() {
    let (w, h, l) = (48usize, 48usize, 64usize);
    let scene = |noise: f32, seed: u64| {
        let mut rng = Pcg64::seed_from_u64(seed);
        let basis: Vec<Vec<f32>> = (0..4)
            .map(|_| (0..l).map(|_| rng.random_range(0.0..1.0)).collect())
            .collect();
        let t: Vec<f32> = (0..w * h)
            .flat_map(|p| {
                let c: Vec<f32> = (0..4)
                    .map(|k| ((p * (k + 3)) % 11) as f32 / 11.0 + 0.1)
                    .collect();
                let row: Vec<f32> = (0..l)
                    .map(|j| {
                        let v: f32 = (0..4).map(|k| c[k] * basis[k][j]).sum();
                        v * (1.0 + noise * rng.random_range(-1.0f32..1.0))
                    })
                    .collect();
                row
            })
            .collect();
        crate::DenseSource {
            width: w,
            height: h,
            lights: l,
            t,
            mask: Vec::new(),
        }
    };
    let active: Vec<u32> = (0..(w * h) as u32).collect();
    for (noise, lossy) in [(0.1f32, true), (0.0, false)] {
        let src = scene(noise, 9);
        let mut c = BasisCache::new(&active, l, 5);
        let energy = if lossy { 0.999 } else { 0.99999 };
        let b = fit(&mut c, &src, 2200, energy, true, &|_, _| {}, &|_| true).expect("basis");
        assert!(b.held_out);
        // ‖h − h V Vᵀ‖² of every held-out row, in f64 from the source's rows.
        let (mut want, mut norm2) = (0.0, 0.0);
        for (_, &p) in b
            .sample
            .iter()
            .enumerate()
            .filter(|&(k, _)| sample::held_out(k))
        {
            let t = &src.t[p as usize * l..(p as usize + 1) * l];
            let row = Mat::from_fn(1, l, |_, j| t[j] as f64);
            let x = crate::dense::matmul(row.as_ref(), b.v.as_ref());
            let back = crate::dense::matmul(x.as_ref(), b.v.as_ref().transpose());
            want += (0..l)
                .map(|j| (row[(0, j)] - back[(0, j)]).powi(2))
                .sum::<f64>();
            norm2 += row.squared_norm_l2();
        }
        let est = b.loss2_est * c.rows.hold_rows as f64 / active.len() as f64;
        if lossy {
            assert!(want > 1e-4 * norm2, "{want}");
            assert!((est - want).abs() <= 1e-9 * want, "{est} against {want}");
        } else {
            // The rows' own f32 rounding.
            assert!(want <= 1e-9 * norm2 && est <= 1e-9 * norm2, "{est} {want}");
        }
    }
}

/// With every sampled row in the operator, the f32 image of the fitted rows' Gram plus the
/// held-out rows' `HᵀH` ([`GramF32::add_held_out`]) is the f32 image of the whole sample's Gram:
/// rows spanning 10⁶ in scale, some lights dark in one batch and lit in another.
#[test]
fn the_held_out_rows_join_the_f32_operator() {
    let (w, h, l) = (40usize, 40usize, 24usize);
    let mut rng = Pcg64::seed_from_u64(21);
    let src = dense(w, h, l, |p, j| {
        if p < 900 && j % 7 == 3 {
            return 0.0;
        }
        let scale = if p % 13 == 0 { 1e-6 } else { 1.0 };
        scale * rng.random_range(0.0f32..1.0)
    });
    let t = &src.t;
    let active: Vec<u32> = (0..(w * h) as u32).collect();
    let mut c = BasisCache::new(&active, l, 3);
    c.grow_to(&src, w * h, &|_, _| {}).expect("rows");
    assert!(c.rows.hold_rows > 0);
    let support = c.gram.support();
    let g = c.gram.lower().expect("the Gram route");
    let mut op = GramF32::from_lower(g);
    op.add_held_out(c.rows.batches(), &positions(&support, l));
    let n = support.len();
    let mut want = Mat::<f64>::zeros(n, n);
    for row in t.chunks_exact(l) {
        for (a, &ja) in support.iter().enumerate() {
            for (b, &jb) in support.iter().enumerate() {
                want[(a, b)] += row[ja] as f64 * row[jb] as f64;
            }
        }
    }
    let big = want.norm_max();
    let mut worst = 0.0f64;
    for j in 0..n {
        for i in 0..n {
            let got = op.a()[(i, j)] as f64 * op.unscale();
            worst = worst.max((got - want[(i, j)]).abs());
        }
    }
    assert!(worst <= 1e-6 * big, "worst {worst:e} of {big:e}");
}

/// Past its cap the cache keeps only the held-out rows: the others are not served (the
/// tile pass traces them again), and the basis is the same bits as with every row kept.
#[test]
fn the_row_cache_stops_at_its_cap_and_changes_nothing_else() {
    let (w, h, l) = (48usize, 48usize, 24usize);
    let mut rng = Pcg64::seed_from_u64(11);
    let src = dense(w, h, l, |p, j| {
        ((p % 7) as f32 * 0.3 + (j as f32 * 0.1).sin()) * (1.0 + rng.random_range(0.0..0.01))
    });
    let active: Vec<u32> = (0..(w * h) as u32).collect();
    let fit = |cap: usize| {
        let mut c = BasisCache::new(&active, l, 5);
        c.rows.cap = cap;
        let b = fit(&mut c, &src, 2200, 0.999, true, &|_, _| {}, &|_| true).expect("basis");
        (c, b)
    };
    let (all, b_all) = fit(usize::MAX);
    // Room for the first batch of 2048 rows only: the second (152 more, so that the loss is
    // estimated on held-out rows) keeps its held-out fifth.
    let (capped, b_capped) = fit(4 * 2048 * l);
    assert_eq!(b_all.v, b_capped.v, "the cap changed the basis");
    assert_eq!(b_all.loss2_est, b_capped.loss2_est);
    assert!(b_all.held_out);
    assert_eq!(all.rows.kept(), all.sample.len());
    assert!(capped.rows.kept() < capped.sample.len());
    let mut row = vec![0.0f32; l];
    let (mut served, mut refused) = (0, 0);
    for &p in &capped.sample {
        if capped.rows.row(p, &mut row) {
            let want = &src.t[p as usize * l..(p as usize + 1) * l];
            assert_eq!(row.as_slice(), want, "pixel {p}");
            served += 1;
        } else {
            refused += 1;
        }
    }
    assert_eq!(served, capped.rows.kept());
    assert!(
        refused > 0 && served > 0,
        "{served} served, {refused} refused"
    );
    // Every row of the first batch, the held-out ones of the second.
    let second = (2048..capped.sample.len())
        .filter(|&k| sample::held_out(k))
        .count();
    assert_eq!(capped.rows.kept(), 2048 + second);
    assert!(capped.rows.bytes() <= 4 * (2048 + second) * l);
}

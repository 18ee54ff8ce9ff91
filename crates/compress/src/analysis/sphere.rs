//! The 3D step of the theory (paper §2.2, Fig. 6). A patch is the spherical cap `θ ≤ β`, the
//! transport of a radially symmetric lobe is `T(α, γ) = f(α·γ)` (eq. 15) and its covariance is
//! `M(α₁, α₂) = ∫ f(α₁·γ) f(γ·α₂) dγ = g(α₁·α₂)` (eq. 16). The eigenvalues of `M` on the cap are
//! set against the Legendre coefficients of `g` with `0 ≤ θ ≤ β` stretched to `[0, π]`, and the
//! approximate scale theorem for Legendre coefficients is checked.
//!
//! Coefficients are in the Funk–Hecke normalisation `h_l = 2π ∫₀^π h(θ) P_l(cos θ) sin θ dθ`
//! (Ramamoorthi and Hanrahan's `Â_l`): `h_l` is the eigenvalue of the kernel `h(α·α′)` on the
//! whole sphere for every `Y_lm`, so `g_l = f_l²` (the addition theorem behind eq. 16) and the
//! coefficients are on the scale of the eigenvalues they predict.

use std::f64::consts::{FRAC_PI_2, PI};

use faer::Mat;
use serde::Serialize;

/// Errors of the 3D analysis.
#[derive(Debug, thiserror::Error)]
pub enum SphereError {
    /// The Phong exponent is not finite or too small for a band-limited `g`.
    #[error(
        "Phong exponent s = {0}: the 3D analysis needs a finite s ≥ {min} (broader lobes are not \
         band-limited enough for the truncated Legendre series of g)",
        min = PhongLobe::MIN_EXPONENT
    )]
    Exponent(f64),
    /// The cap half-angle is outside `(0, π]`.
    #[error("cap half-angle β = {0}: expected 0 < β ≤ π")]
    HalfAngle(f64),
    /// An SVD of one azimuthal block of `M` did not converge.
    #[error("the singular values of the cap covariance's block m = {m} did not converge")]
    Svd {
        /// Azimuthal frequency of the block.
        m: usize,
    },
}

/// Gauss–Legendre nodes of every Legendre coefficient here. The integrand
/// `h(θ) P_l(cos θ) sin θ` is analytic in θ and oscillates at most at the frequency
/// `ω = l + 1 + ω_h`, `ω_h` that of `h` (`s` for the lobe `cos^s θ`, at most `8√s` for `g`);
/// Gauss–Legendre needs about π/2 nodes per wavelength, `ω θ_max / 4` nodes in all: 512 nodes
/// resolve `ω ≤ 650` on `[0, π]`, against `ω ≈ 175` in the report (`l ≤ 60`, `s ≤ 200`) and
/// `ω ≈ 430` in the unit test that holds 512 against 1024 nodes (`l ≤ 200`, `s = 800`).
pub const LEGENDRE_NODES: usize = 512;

/// Gauss–Legendre nodes (descending) and weights on `[−1, 1]`: Newton's method on `P_n` from
/// Tricomi's estimates of its roots.
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    let (mut x, mut w) = (vec![0.0; n], vec![0.0; n]);
    for k in 0..n.div_ceil(2) {
        let mut t = (PI * (k as f64 + 0.75) / (n as f64 + 0.5)).cos();
        for _ in 0..32 {
            let step = legendre_and_derivative(n, t);
            let dt = step.0 / step.1;
            t -= dt;
            if dt.abs() <= 4.0 * f64::EPSILON {
                break;
            }
        }
        let dp = legendre_and_derivative(n, t).1;
        let wk = 2.0 / ((1.0 - t * t) * dp * dp);
        (x[k], x[n - 1 - k]) = (t, -t);
        (w[k], w[n - 1 - k]) = (wk, wk);
    }
    (x, w)
}

/// `(P_n(x), P_n′(x))` for `|x| < 1`.
fn legendre_and_derivative(n: usize, x: f64) -> (f64, f64) {
    let (mut p0, mut p1) = (1.0, x);
    if n == 0 {
        return (1.0, 0.0);
    }
    for l in 1..n {
        let p2 = ((2 * l + 1) as f64 * x * p1 - l as f64 * p0) / (l + 1) as f64;
        (p0, p1) = (p1, p2);
    }
    (p1, n as f64 * (x * p1 - p0) / (x * x - 1.0))
}

/// `P_0(x) … P_L(x)` into `out` (`L = out.len() − 1`) by the three-term recurrence.
fn legendre_row(x: f64, out: &mut [f64]) {
    for l in 0..out.len() {
        out[l] = match l {
            0 => 1.0,
            1 => x,
            _ => ((2 * l - 1) as f64 * x * out[l - 1] - (l - 1) as f64 * out[l - 2]) / l as f64,
        };
    }
}

/// `h_l = 2π ∫₀^θmax h(θ) P_l(cos θ) sin θ dθ` for `l = 0 … lmax` (`h` zero past `theta_max`),
/// by [`LEGENDRE_NODES`]-point Gauss–Legendre quadrature in θ.
pub fn legendre_coefficients(h: impl Fn(f64) -> f64, theta_max: f64, lmax: usize) -> Vec<f64> {
    legendre_coefficients_with(h, theta_max, lmax, LEGENDRE_NODES)
}

fn legendre_coefficients_with(
    h: impl Fn(f64) -> f64,
    theta_max: f64,
    lmax: usize,
    nodes: usize,
) -> Vec<f64> {
    let (t, w) = gauss_legendre(nodes);
    let (mut out, mut p) = (vec![0.0; lmax + 1], vec![0.0; lmax + 1]);
    for (&tk, &wk) in t.iter().zip(&w) {
        let theta = 0.5 * theta_max * (1.0 + tk);
        let weight = PI * theta_max * wk * h(theta) * theta.sin();
        legendre_row(theta.cos(), &mut p);
        for (o, pl) in out.iter_mut().zip(&p) {
            *o += weight * pl;
        }
    }
    out
}

/// The Phong lobe `f(x) = max(x, 0)^s` of eq. 15 with its Legendre coefficients `f_l` and
/// `g = f ⊗ f`.
#[derive(Clone, Debug)]
pub struct PhongLobe {
    s: f64,
    /// `f_0 … f_L`, `L = ⌈8√s⌉`: `f_l / f_0 ≈ exp(−l(l+1)/2s)` until the algebraic tail of the
    /// clamp at `x = 0` takes over; past `L` both are below `10⁻¹³` for
    /// `s ≥` [`Self::MIN_EXPONENT`].
    f: Vec<f64>,
}

impl PhongLobe {
    /// Smallest exponent accepted: the clamp's tail past `L` is `2·10⁻¹⁴ f_0` at `s = 20` and
    /// grows fast below (`10⁻⁸` at `s = 8`), by the closed form `∫₀¹ xˢ P_l(x) dx`.
    pub const MIN_EXPONENT: f64 = 20.0;

    /// The lobe of exponent `s`, its coefficients by quadrature over its support `θ ≤ π/2`.
    pub fn new(s: f64) -> Result<Self, SphereError> {
        if !(s.is_finite() && s >= Self::MIN_EXPONENT) {
            return Err(SphereError::Exponent(s));
        }
        let bandwidth = (8.0 * s.sqrt()).ceil() as usize;
        let f = legendre_coefficients(|t| t.cos().powf(s), FRAC_PI_2, bandwidth);
        Ok(Self { s, f })
    }

    /// The degree `L` past which `f_l` is taken as zero.
    pub fn bandwidth(&self) -> usize {
        self.f.len() - 1
    }

    /// `f(x)`, `x` the cosine of the angle to the lobe's axis.
    pub fn f(&self, x: f64) -> f64 {
        x.max(0.0).powf(self.s)
    }

    /// `G_l = f_l²`, zero past the bandwidth.
    pub fn g_coefficient(&self, l: usize) -> f64 {
        self.f.get(l).map_or(0.0, |f| f * f)
    }

    /// `g(θ) = Σ_l (2l+1)/(4π) f_l² P_l(cos θ)`: `M` at two points `θ` apart (eq. 16).
    pub fn g(&self, theta: f64) -> f64 {
        let mut p = vec![0.0; self.f.len()];
        legendre_row(theta.cos(), &mut p);
        p.iter()
            .enumerate()
            .map(|(l, pl)| (2 * l + 1) as f64 / (4.0 * PI) * self.g_coefficient(l) * pl)
            .sum()
    }
}

/// `c_l = β′² G_l(β)` for `l = 0 … lmax`: the Legendre coefficients of `g(β′θ)`, `β′ = β/π`
/// (`g` over `0 ≤ θ ≤ β` stretched to `[0, π]`), times `β′²`, the two-dimensional Jacobian of
/// the stretch (eq. 10's `β′` on a line), so that `c_0 ≈ ∫ g = λ_0` for a cap much wider than
/// `g`.
pub fn stretched_coefficients(lobe: &PhongLobe, beta: f64, lmax: usize) -> Vec<f64> {
    let b = beta / PI;
    legendre_coefficients(|t| lobe.g(b * t), PI, lmax)
        .into_iter()
        .map(|c| b * b * c)
        .collect()
}

/// The spectrum of `M` on a cap next to the coefficients that predict it (Fig. 6a, b).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CapSpectrum {
    /// Phong exponent `s`.
    pub s: f64,
    /// Cap half-angle β (radians).
    pub beta: f64,
    /// Eigenvalues of `M` on the cap, descending, each of azimuthal frequency `m ≠ 0` twice.
    pub eigenvalues: Vec<f64>,
    /// Eigenvalues of the radially symmetric (`m = 0`) eigenfunctions, descending: `λ_l⁽⁰⁾`,
    /// the ones a coefficient of the radially symmetric `g` stands for (the paper's footnote 7).
    pub radial: Vec<f64>,
    /// The prediction `c_l = β′² G_l(β)` of [`stretched_coefficients`], `l = 0 … lmax`.
    pub coefficients: Vec<f64>,
}

/// Eigenvalues of `M` for the Phong lobe of exponent `s` on the cap of half-angle `beta`, and
/// the stretched coefficients up to `lmax`.
pub fn cap_spectrum(s: f64, beta: f64, lmax: usize) -> Result<CapSpectrum, SphereError> {
    if !(beta > 0.0 && beta <= PI) {
        return Err(SphereError::HalfAngle(beta));
    }
    let lobe = PhongLobe::new(s)?;
    let l = lobe.bandwidth();
    let blocks = azimuthal_spectra(&lobe, beta, l + 1, l)?;
    let n_phi = 2 * l + 2;
    let mut eigenvalues: Vec<f64> = Vec::new();
    for (m, block) in blocks.iter().enumerate() {
        let copies = if m == 0 || 2 * m == n_phi { 1 } else { 2 };
        for &e in block {
            eigenvalues.extend(std::iter::repeat_n(e, copies));
        }
    }
    eigenvalues.sort_by(|a, b| b.total_cmp(a));
    Ok(CapSpectrum {
        s,
        beta,
        eigenvalues,
        radial: blocks[0].clone(),
        coefficients: stretched_coefficients(&lobe, beta, lmax),
    })
}

/// The cap sample and the light directions of [`azimuthal_spectra`]: `rings` Gauss–Legendre
/// nodes in `cos θ` over `[cos β, 1]` and `bandwidth + 1` over `[−1, 1]`, every ring on the same
/// `n_φ = 2·bandwidth + 2` equally spaced azimuths. The light rule integrates spherical
/// polynomials of degree `2·bandwidth` exactly, so `M = T V Tᵀ` is eq. 16 to rounding for a
/// lobe band-limited to `bandwidth`.
struct CapGrid {
    /// `(cos θ, sin θ, weight)` of each cap ring, the weight per point.
    rings: Vec<(f64, f64, f64)>,
    /// The same for each ring of lights.
    lights: Vec<(f64, f64, f64)>,
    n_phi: usize,
}

impl CapGrid {
    fn new(beta: f64, rings: usize, bandwidth: usize) -> Self {
        let n_phi = 2 * bandwidth + 2;
        let dphi = 2.0 * PI / n_phi as f64;
        let on = |lo: f64, n: usize| {
            let (t, w) = gauss_legendre(n);
            t.iter()
                .zip(&w)
                .map(|(&t, &w)| {
                    let z = lo + 0.5 * (1.0 - lo) * (1.0 + t);
                    (
                        z,
                        (1.0 - z * z).max(0.0).sqrt(),
                        0.5 * (1.0 - lo) * w * dphi,
                    )
                })
                .collect()
        };
        Self {
            rings: on(beta.cos(), rings),
            lights: on(-1.0, bandwidth + 1),
            n_phi,
        }
    }

    /// `T` between the point at azimuth 0 of cap ring `a` and light `p` of light ring `c`.
    fn t(&self, lobe: &PhongLobe, a: usize, c: usize, p: usize) -> f64 {
        let ((za, ra, _), (zc, rc, _)) = (self.rings[a], self.lights[c]);
        let phi = 2.0 * PI * p as f64 / self.n_phi as f64;
        lobe.f(za * zc + ra * rc * phi.cos())
    }
}

/// Eigenvalues of the Nyström discretisation `W^½ T V Tᵀ W^½` of `M` on the cap (`W`, `V` the
/// quadrature weights of [`CapGrid`]), one descending list per azimuthal frequency
/// `m = 0 … n_φ/2`. The lights share the cap's azimuths, so `M` is block-circulant over the
/// `n_φ` rotations and its eigenvalues are those of `B_m B_mᵀ`, `B_m[a][c] = √(w_a v_c)
/// Σ_p T(a, c, p) cos(2π m p / n_φ)` (T is even in `p`): the squared singular values of `B_m`,
/// accurate down to the rounding of `B_m` rather than of `B_m B_mᵀ`.
fn azimuthal_spectra(
    lobe: &PhongLobe,
    beta: f64,
    rings: usize,
    bandwidth: usize,
) -> Result<Vec<Vec<f64>>, SphereError> {
    let grid = CapGrid::new(beta, rings, bandwidth);
    let n_phi = grid.n_phi;
    let cosines: Vec<f64> = (0..n_phi)
        .map(|k| (2.0 * PI * k as f64 / n_phi as f64).cos())
        .collect();
    let (na, nc) = (grid.rings.len(), grid.lights.len());
    let t: Vec<f64> = (0..na * nc * n_phi)
        .map(|i| grid.t(lobe, i / (nc * n_phi), i / n_phi % nc, i % n_phi))
        .collect();
    (0..=n_phi / 2)
        .map(|m| {
            let b = Mat::from_fn(na, nc, |a, c| {
                let row = &t[(a * nc + c) * n_phi..][..n_phi];
                let sum: f64 = row
                    .iter()
                    .enumerate()
                    .map(|(p, x)| x * cosines[m * p % n_phi])
                    .sum();
                (grid.rings[a].2 * grid.lights[c].2).sqrt() * sum
            });
            let mut sv = b.singular_values().map_err(|_| SphereError::Svd { m })?;
            sv.sort_by(|x, y| y.total_cmp(x));
            Ok(sv.into_iter().map(|x| x * x).collect())
        })
        .collect()
}

/// The scale theorem checked on Legendre coefficients (Fig. 6c, d).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScaleCheck {
    /// Phong exponent `s`.
    pub s: f64,
    /// `G_{2l}` of `g`, `l = 0 … lmax`.
    pub original: Vec<f64>,
    /// `¼ G′_l` of `g′(θ) = g(θ/2)`, `l = 0 … lmax`.
    pub stretched: Vec<f64>,
    /// `√(G_{2l} G_{2l+1})`, the geometric mean standing for `G_{2l+½}`: `P_l(cos θ)` oscillates
    /// at `l + ½`, which the stretch doubles to `2l + 1`, the frequency of degree `2l + ½` rather
    /// than `2l`; `¼ G′_l` tracks this more closely than `G_{2l}`.
    pub half_step: Vec<f64>,
}

/// `¼ G′_l` of the twice wider `g′(θ) = g(θ/2)` against `G_{2l}` of `g` for the Phong lobe of
/// exponent `s`. The factor ¼ is the stretch's two-dimensional Jacobian, as in
/// [`stretched_coefficients`] (this `g′` is the stretched `g` of the hemisphere, β = π/2); the
/// printed `g′ = 2g(2θ)` is the same relation read from the narrower function, whose
/// coefficients satisfy `G′_{2l} ≈ ½ G_l`.
pub fn scale_check(s: f64, lmax: usize) -> Result<ScaleCheck, SphereError> {
    let lobe = PhongLobe::new(s)?;
    Ok(ScaleCheck {
        s,
        original: (0..=lmax).map(|l| lobe.g_coefficient(2 * l)).collect(),
        half_step: (0..=lmax)
            .map(|l| (lobe.g_coefficient(2 * l) * lobe.g_coefficient(2 * l + 1)).sqrt())
            .collect(),
        stretched: stretched_coefficients(&lobe, FRAC_PI_2, lmax),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_legendre_integrates_polynomials_of_degree_2n_minus_1() {
        for n in [1, 2, 7, 64, 512] {
            let (x, w) = gauss_legendre(n);
            assert!((w.iter().sum::<f64>() - 2.0).abs() < 1e-13, "n = {n}");
            let k = 2 * n - 2; // even degree: ∫ x^k = 2/(k+1)
            let q: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(k as i32)).sum();
            assert!((q - 2.0 / (k + 1) as f64).abs() < 1e-13, "n = {n}: {q}");
        }
    }

    /// Ramamoorthi and Hanrahan's `Â_l` of the clamped cosine `max(cos θ, 0)`.
    fn clamped_cosine(l: usize) -> f64 {
        match l {
            0 => PI,
            1 => 2.0 * PI / 3.0,
            _ if l % 2 == 1 => 0.0,
            // Â_l = 2π (−1)^{l/2 − 1} / ((l + 2)(l − 1)) · l! / (2^l ((l/2)!)²)
            _ => {
                let half = l / 2;
                let binom = (1..=half).fold(1.0, |b, k| b * (half + k) as f64 / k as f64);
                let sign = if half % 2 == 1 { 1.0 } else { -1.0 };
                2.0 * PI * sign * binom / (2f64.powi(l as i32) * ((l + 2) * (l - 1)) as f64)
            }
        }
    }

    #[test]
    fn the_clamped_cosine_has_its_closed_form_coefficients() {
        assert!((clamped_cosine(2) - PI / 4.0).abs() < 1e-15);
        assert!((clamped_cosine(4) + PI / 24.0).abs() < 1e-15);
        let a = legendre_coefficients(|t| t.cos().max(0.0), FRAC_PI_2, 40);
        for (l, al) in a.iter().enumerate() {
            assert!(
                (al - clamped_cosine(l)).abs() < 1e-10,
                "Â_{l} = {al}, closed form {}",
                clamped_cosine(l)
            );
        }
    }

    #[test]
    fn legendre_nodes_are_converged() {
        let lobe = PhongLobe::new(800.0).unwrap();
        for beta in [FRAC_PI_2, PI] {
            let b = beta / PI;
            let h = |t: f64| lobe.g(b * t);
            let (c, fine) = (
                legendre_coefficients_with(h, PI, 200, LEGENDRE_NODES),
                legendre_coefficients_with(h, PI, 200, 2 * LEGENDRE_NODES),
            );
            let worst = c
                .iter()
                .zip(&fine)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-14 * fine[0], "β = {beta}: {worst:e}");
        }
    }

    #[test]
    fn g_is_the_self_convolution_of_f() {
        // Unstretched (β = π), the coefficients of g are f_l² (eq. 16 by the addition theorem).
        let lobe = PhongLobe::new(100.0).unwrap();
        let c = stretched_coefficients(&lobe, PI, 60);
        for (l, cl) in c.iter().enumerate() {
            assert!((cl - lobe.g_coefficient(l)).abs() < 1e-13 * c[0], "l = {l}");
        }
        // g(0) = ∫ f(ω·n)² dω = 2π/(2s + 1).
        assert!((lobe.g(0.0) - 2.0 * PI / 201.0).abs() < 1e-13);
    }

    #[test]
    fn the_azimuthal_blocks_hold_the_spectrum_of_the_dense_m() {
        let lobe = PhongLobe::new(20.0).unwrap();
        let (beta, rings, bandwidth) = (1.0, 5, 6);
        let grid = CapGrid::new(beta, rings, bandwidth);
        let n_phi = grid.n_phi;
        // Point (a, q) and light (c, p); T depends on p − q only.
        let (np, nl) = (rings * n_phi, grid.lights.len() * n_phi);
        let t = Mat::from_fn(np, nl, |i, j| {
            let (a, q, c, p) = (i / n_phi, i % n_phi, j / n_phi, j % n_phi);
            let w = (grid.rings[a].2 * grid.lights[c].2).sqrt();
            w * grid.t(&lobe, a, c, (p + n_phi - q) % n_phi)
        });
        let m = &t * t.transpose();
        let mut dense = m.self_adjoint_eigenvalues(faer::Side::Lower).unwrap();
        dense.sort_by(|a, b| b.total_cmp(a));
        let blocks = azimuthal_spectra(&lobe, beta, rings, bandwidth).unwrap();
        let mut union = Vec::new();
        for (m, b) in blocks.iter().enumerate() {
            let copies = if m == 0 || 2 * m == n_phi { 1 } else { 2 };
            for &e in b {
                union.extend(std::iter::repeat_n(e, copies));
            }
        }
        union.sort_by(|a, b| b.total_cmp(a));
        assert_eq!(union.len(), dense.len());
        for (k, (u, d)) in union.iter().zip(&dense).enumerate() {
            assert!((u - d).abs() < 1e-12 * dense[0], "k = {k}: {u} vs {d}");
        }
    }

    /// Leading `l` whose value is at least `1e-3` of the first: the 0.1 % bandwidth of the
    /// paper's footnote 6.
    fn bandwidth(v: &[f64]) -> usize {
        v.iter().take_while(|&&x| x >= 1e-3 * v[0]).count()
    }

    #[test]
    fn radial_eigenvalues_follow_the_stretched_coefficients() {
        // Fig. 6a, b: s = 100, β = π/4 and π/2, over every l (the plot shows them down to
        // 10⁻¹² λ_0). Tolerances: the leading values within 5 %, every other l within 2 % of
        // λ_0, and the 0.1 % bandwidths within one degree of each other.
        for beta in [PI / 4.0, FRAC_PI_2] {
            let c = cap_spectrum(100.0, beta, 40).unwrap();
            let lambda0 = c.eigenvalues[0];
            assert_eq!(
                lambda0, c.radial[0],
                "the top eigenfunction is radially symmetric"
            );
            let lead = c.coefficients[0] / lambda0;
            assert!((lead - 1.0).abs() < 0.05, "β = {beta}: c_0/λ_0 = {lead}");
            let worst = c.radial[1..]
                .iter()
                .zip(&c.coefficients[1..])
                .map(|(e, k)| (e - k).abs() / lambda0)
                .fold(0.0, f64::max);
            assert!(worst < 0.02, "β = {beta}: max |λ_l − c_l| / λ_0 = {worst}");
            let (be, bc) = (bandwidth(&c.radial), bandwidth(&c.coefficients));
            assert!(be.abs_diff(bc) <= 1, "β = {beta}: bandwidths {be} vs {bc}");
        }
    }

    #[test]
    fn the_scale_relation_holds_for_high_degrees() {
        // Fig. 6c, d: ¼ G′_l against G_{2l} for l ≥ 20, down to 10⁻¹² G_0 (below that the
        // coefficients of g′ reach the rounding of their quadrature). Tolerance: within a
        // factor 1.5 either way.
        for s in [200.0, 800.0] {
            let c = scale_check(s, 120).unwrap();
            let g0 = c.original[0];
            let tested: Vec<(usize, f64)> = (20..=120)
                .take_while(|&l| c.original[l] >= 1e-12 * g0)
                .map(|l| (l, c.stretched[l] / c.original[l]))
                .collect();
            assert!(tested.len() >= 10, "s = {s}: only {} degrees", tested.len());
            for (l, r) in tested {
                assert!(
                    (1.0 / 1.5..1.5).contains(&r),
                    "s = {s}, l = {l}: ¼G′_l / G_2l = {r}"
                );
            }
        }
    }

    #[test]
    fn bad_inputs_are_refused() {
        assert!(matches!(
            PhongLobe::new(10.0),
            Err(SphereError::Exponent(_))
        ));
        assert!(matches!(
            PhongLobe::new(f64::NAN),
            Err(SphereError::Exponent(_))
        ));
        assert!(matches!(
            cap_spectrum(100.0, 0.0, 10),
            Err(SphereError::HalfAngle(_))
        ));
        assert!(matches!(
            cap_spectrum(100.0, 4.0, 10),
            Err(SphereError::HalfAngle(_))
        ));
    }
}

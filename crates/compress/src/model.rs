//! The compressed model that `render` evaluates (DESIGN §6): a global light basis and a set of
//! blocks (clusters of pixels), each with a local basis `U_i` and `W_i = S_i V_iᵀ`.
//!
//! Rendering (DESIGN §7): `L_g = V_gᵀ L` (N × 3), `c_i = W_i L_g` (n_i × 3),
//! `B_x = a_x ⊙ (U_i c_i)_x` for the pixels x of block i. Pixels with `mask == 0` see the
//! environment directly along `normal` (which then holds the view direction) and belong to no
//! block.

/// One block (cluster) of pixels sharing a local basis: `p` pixels, `n` local basis vectors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Block {
    /// Bounding rectangle in pixels: left column (for quadtree and fixed blocks the rectangle is
    /// the block; for CPCA clusters it only bounds the cluster).
    pub x0: u32,
    /// Top row of the bounding rectangle.
    pub y0: u32,
    /// Width of the bounding rectangle.
    pub w: u32,
    /// Height of the bounding rectangle.
    pub h: u32,
    /// Number of pixels `p_i` (entries of `pixels` from `pixel_offset`).
    pub p: u32,
    /// Number of local basis vectors `n_i` (may be 0 for an all-black block).
    pub n: u32,
    /// Offset of the block's pixel list in [`Model::pixels`].
    pub pixel_offset: u64,
    /// Offset of `U_i` (`p × n`, row-major, rows in pixel-list order) in [`Model::u`].
    pub u_offset: u64,
    /// Offset of `W_i` (`n × N`, row-major) in [`Model::w`].
    pub w_offset: u64,
    /// Offset of the block's `n` singular values (descending) in [`Model::sigma`].
    pub sigma_offset: u64,
}

impl Block {
    /// Cost of the block in multiply-adds per frame (and floats of storage), paper eq. (19):
    /// `c_i = n_i (N + p_i)`.
    pub fn cost(&self, n_global: usize) -> u64 {
        self.n as u64 * (n_global as u64 + self.p as u64)
    }
}

/// Error accounting of a compressed model, in the Frobenius norm of the uncompressed `T`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct ErrorStats {
    /// `‖T‖_F` over the active pixels.
    pub norm_t: f64,
    /// `‖T (I − V_g V_gᵀ)‖_F`: what the global projection loses.
    pub global_loss: f64,
    /// `‖X − X̃‖_F` summed over blocks in the projected space: what block truncation loses.
    pub block_loss: f64,
    /// Achieved `‖T − T̃‖_F / ‖T‖_F` (the two losses add in squares).
    pub rel_error: f64,
}

/// A compressed transport model.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Model {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Cubemap resolution `R`; the light count is `l = 6 R²`.
    pub cube: u32,
    /// Global basis count `N`.
    pub n_global: u32,
    /// Tolerance ε the model was built for (relative Frobenius error).
    pub tolerance: f64,
    /// Method that built it (`adaptive`, `global`, `blocks:B`, `cpca:K`, `cpca-adaptive`).
    pub method: String,
    /// Error accounting.
    pub error: ErrorStats,
    /// Opaque JSON written by the application: effect plan, bake settings, timings.
    pub meta_json: String,
    /// Global light basis `V_g`, `l × N` row-major (`basis[j·N + k]`), orthonormal columns;
    /// empty when `lit` is the basis.
    pub basis: Vec<f32>,
    /// When not empty, `V_g` is the selection of these `N` cube texels (increasing): `L_g` is
    /// `L` at the lights some pixel sees (the `image-adaptive` method).
    pub lit: Vec<u32>,
    /// The image error measured when the model was built, when its method measures it.
    pub accuracy: Option<crate::accuracy::ImageAccuracy>,
    /// Blocks (clusters).
    pub blocks: Vec<Block>,
    /// Pixel indices (`y · width + x`) of all blocks, concatenated.
    pub pixels: Vec<u32>,
    /// Local bases `U_i` of all blocks, concatenated.
    pub u: Vec<f32>,
    /// `W_i = S_i V_iᵀ` of all blocks, concatenated.
    pub w: Vec<f32>,
    /// Singular values of all blocks, concatenated (descending within a block).
    pub sigma: Vec<f32>,
    /// Per-pixel RGB albedo `a_x` multiplying `(U c)_x` (linear).
    pub albedo: Vec<[f32; 3]>,
    /// Per-pixel mask: 1 = sees the scene (in a block), 0 = sees the environment directly.
    pub mask: Vec<u8>,
    /// Per-pixel world-space unit normal; for `mask == 0` pixels, the view direction.
    pub normal: Vec<[f32; 3]>,
}

impl Model {
    /// Number of lights `l = 6 R²`.
    pub fn lights(&self) -> usize {
        6 * self.cube as usize * self.cube as usize
    }

    /// Number of pixels that see the scene (the paper's `P`).
    pub fn active_pixels(&self) -> usize {
        self.mask.iter().filter(|&&m| m != 0).count()
    }

    /// Total cost `Σ n_i (N + p_i)` in multiply-adds per frame.
    pub fn cost_total(&self) -> u64 {
        self.blocks
            .iter()
            .map(|b| b.cost(self.n_global as usize))
            .sum()
    }

    /// Cost per active pixel, the paper's unit (global PCA costs `N`).
    pub fn cost_per_pixel(&self) -> f64 {
        self.cost_total() as f64 / self.active_pixels().max(1) as f64
    }
}

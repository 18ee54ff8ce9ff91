//! GPU relighting of a compressed transport model (docs/design.md §7), after Mahajan et al. 2007,
//! "A Theory of Locally Low Dimensional Light Transport".
//!
//! Per frame, three WGSL compute passes (`shaders/`) evaluate `B = a ⊙ U W V_gᵀ L`:
//! 1. rotate the environment and project it onto the global basis, `L_g = V_gᵀ L` (N × 3);
//! 2. per block, `c_i = W_i L_g` (n_i × 3), one invocation per 4 rows, the rows of consecutive
//!    blocks packed into full workgroups;
//! 3. per pixel: `B_x = a_x ⊙ Σ_k U_i[x, k] c_i[k]`, one invocation per 4 pixels of a block;
//!    pixels that see the environment show it; both write the exposed, tone-mapped sRGB display
//!    value beside the linear one;
//!
//! then the display values are copied into a texture. A frame runs only the passes whose inputs
//! changed ([`FrameStats::stages_run`]). Every pass has an f64 twin in [`cpu`].
//! Device setup ([`Gpu`]) is apart from the passes ([`Relighter`]), which take
//! `&Device, &Queue`.

pub mod cpu;
pub mod env;
pub mod error;
pub mod gpu;
pub mod output;
pub mod probes;
pub mod relighter;
pub mod shaders;
pub mod tonemap;
pub mod validate;

pub use env::{
    DEFAULT_ENV_RES, EnvImage, Environment, SkyParams, load_environment, read_env_image, rotation,
    sky_environment,
};
pub use error::RenderError;
pub use gpu::{Gpu, gpu_tests_disabled};
pub use output::{save_exr, save_png};
pub use relighter::{FrameStats, Relighter, STAGES};
pub use tonemap::{Tonemap, tonemap_to_srgb8};
pub use validate::{keep_counts, validate_model};

/// What a frame shows: the light's rotation, exposure, tone map and run-time truncation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameParams {
    /// Turn of the environment about +Y, degrees.
    pub yaw_deg: f32,
    /// Turn about +X, degrees (applied before yaw).
    pub pitch_deg: f32,
    /// Turn about +Z, degrees (applied first).
    pub roll_deg: f32,
    /// Exposure in stops: the linear image is multiplied by `2^ev` before the tone map.
    pub exposure_ev: f32,
    /// Tone-mapping operator.
    pub tonemap: Tonemap,
    /// Run-time truncation: the fraction of each block's squared singular values that may be
    /// discarded (see [`keep_counts`]); `None` uses every basis.
    pub accuracy: Option<f32>,
}

impl Default for FrameParams {
    fn default() -> Self {
        Self {
            yaw_deg: 0.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
            exposure_ev: 0.0,
            tonemap: Tonemap::Aces,
            accuracy: None,
        }
    }
}

impl FrameParams {
    /// Refuses non-finite angles, exposure or accuracy, naming the parameter: the GPU and the
    /// CPU twin both check with this, so they accept the same frames.
    pub fn check(&self) -> Result<(), RenderError> {
        for (name, v) in [
            ("yaw", self.yaw_deg),
            ("pitch", self.pitch_deg),
            ("roll", self.roll_deg),
            ("exposure", self.exposure_ev),
            ("accuracy", self.accuracy.unwrap_or(0.0)),
        ] {
            if !v.is_finite() {
                return Err(RenderError::BadParameter(format!(
                    "{name} = {v} is not finite"
                )));
            }
        }
        Ok(())
    }

    /// The environment's rotation, [`rotation`]`(yaw, pitch, roll)`.
    pub fn rotation(&self) -> glam::DMat3 {
        rotation(
            self.yaw_deg as f64,
            self.pitch_deg as f64,
            self.roll_deg as f64,
        )
    }
}

/// A linear RGB image, row 0 at the top, pixel `i · width + j`.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Linear RGB per pixel.
    pub rgb: Vec<[f32; 3]>,
}

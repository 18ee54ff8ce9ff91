//! Light-transport baking for relight: scenes (glTF 2.0 or the built-in default), the cubemap
//! light domain, the effect plan, and transport rows `T(x, ·)` traced with obvhs.
//!
//! See docs/design.md §3–4. Rows are produced on demand for any set of pixels, so `compress`
//! can stream them tile by tile without the whole matrix ever being held in memory.
//!
//! ```no_run
//! # fn main() -> Result<(), bake::BakeError> {
//! let scene = bake::default_scene(); // or bake::load_scene(path)?
//! let baker = bake::Baker::new(&scene, &bake::BakeSettings::default())?;
//! println!("{}", baker.plan()); // which effects are simulated, and why
//! let l = baker.cubemap().lights();
//! let pixels: Vec<u32> = (0..64).collect();
//! let mut rows = vec![0.0f32; pixels.len() * l];
//! baker.rows(&pixels, &mut rows)?; // row k = T(pixels[k], ·), B = a_x ⊙ (T L)
//! # Ok(()) }
//! ```
//!
//! Modules by concept: [`scene`] (triangles, materials), [`gltf_load`] (with [`gltf_files`], what it may read), [`mod@default_scene`],
//! [`camera`], [`material`] (the metallic-roughness → Lambert + Phong mapping), [`plan`] (effects
//! on demand), [`baker`] (G-buffer and transport rows, the interreflection estimator),
//! [`settings`], [`error`]; the light domain is the [`cubemap`] crate, re-exported.

pub mod baker;
pub mod camera;
pub mod default_scene;
pub mod error;
mod gbuffer;
pub mod gltf_files;
pub mod gltf_load;
pub mod material;
pub mod plan;
pub mod scene;
pub mod settings;
mod simd_state;
mod trace;

/// The light domain, re-exported so that bake's users name one crate.
pub use ::cubemap::{self, Cubemap};
pub use baker::{Baker, EffectReport, RayBundle, RaySet, available_memory, memory_estimate};
pub use camera::CameraSpec;
pub use default_scene::default_scene;
pub use error::BakeError;
pub use gbuffer::GBuffer;
pub use gltf_files::LoadOptions;
pub use gltf_load::{load_scene, load_scene_with};
pub use material::{Material, Texture, TextureRef, UvTransform};
pub use plan::{EffectChoice, EffectPlan};
pub use scene::{MeshData, Scene};
pub use settings::{BakeSettings, Bounces, CameraOverride, Toggle};

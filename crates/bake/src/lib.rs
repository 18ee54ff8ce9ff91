//! Light-transport baking for relight: scenes (glTF 2.0 or the built-in default), the cubemap
//! light domain, the effect plan, and transport rows `T(x, ·)` traced with obvhs.
//!
//! See DESIGN §3–4. Rows are produced on demand for any set of pixels, so `compress` can stream
//! them tile by tile without the whole matrix ever being held in memory.

pub mod baker;
pub mod camera;
pub mod cubemap;
pub mod default_scene;
pub mod error;
mod gbuffer;
pub mod gltf_load;
pub mod material;
pub mod plan;
pub mod scene;
pub mod settings;
mod trace;

pub use baker::{Baker, EffectReport, memory_estimate};
pub use camera::CameraSpec;
pub use cubemap::Cubemap;
pub use default_scene::default_scene;
pub use error::BakeError;
pub use gbuffer::GBuffer;
pub use gltf_load::load_scene;
pub use material::{Material, Texture, TextureRef, UvTransform};
pub use plan::{EffectChoice, EffectPlan};
pub use scene::{MeshData, Scene};
pub use settings::{BakeSettings, Bounces, CameraOverride, Toggle};

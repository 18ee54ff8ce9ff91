//! Light-transport baking for relight: scenes (glTF 2.0 or the built-in default), the cubemap
//! light domain, the effect plan, and transport rows `T(x, ·)` traced with obvhs.
//!
//! See DESIGN §3–4. Rows are produced on demand for any set of pixels, so `compress` can stream
//! them tile by tile without the whole matrix ever being held in memory.

pub mod cubemap;

pub use cubemap::Cubemap;

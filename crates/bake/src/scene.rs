//! A scene: world-space triangles with shading normals, UVs and materials, plus an optional
//! camera. Built from glTF ([`crate::load_scene`]), by [`crate::default_scene()`], or by hand.

use glam::{Mat3, Mat4, Vec2, Vec3};

use crate::camera::CameraSpec;
use crate::error::BakeError;
use crate::material::{Material, Texture};

/// World-space triangles, materials, textures and the scene's own camera (if any).
#[derive(Clone, Debug, Default)]
pub struct Scene {
    pub(crate) positions: Vec<[Vec3; 3]>,
    pub(crate) normals: Vec<[Vec3; 3]>,
    pub(crate) uvs: Vec<[Vec2; 3]>,
    pub(crate) material: Vec<u32>,
    materials: Vec<Material>,
    textures: Vec<Texture>,
    camera: Option<CameraSpec>,
    skipped_degenerate: usize,
    /// Triangles skipped because their area overflows f32 (not degenerate).
    skipped_too_large: usize,
    /// Triangles skipped because their area underflows f32 (not degenerate).
    skipped_too_small: usize,
    warnings: Vec<String>,
}

/// One mesh handed to [`Scene::add_mesh`]: object-space vertex data and optional indices.
#[derive(Clone, Copy, Debug)]
pub struct MeshData<'a> {
    /// Name used in error messages.
    pub name: &'a str,
    /// Vertex positions.
    pub positions: &'a [Vec3],
    /// Vertex normals; when absent (or of the wrong length) flat face normals are used.
    pub normals: Option<&'a [Vec3]>,
    /// Texture coordinates (set 0); zero when absent.
    pub uvs: Option<&'a [Vec2]>,
    /// Triangle-list indices; when absent the vertices are taken three at a time.
    pub indices: Option<&'a [u32]>,
    /// Index of the material (from [`Scene::add_material`]).
    pub material: u32,
}

/// For a triangle that fails the f32 area test: whether its area overflows f32 (`Some(true)`,
/// coordinates near ±1e38) or underflows it (`Some(false)`, sides near 1e-19 and below) though
/// the triangle is not degenerate, or `None` if it is degenerate.
fn area_out_of_f32(p: [Vec3; 3]) -> Option<bool> {
    let d = p.map(|v| v.as_dvec3());
    let (e1, e2) = (d[1] - d[0], d[2] - d[0]);
    let len = e1.cross(e2).length();
    if !(len > 1e-6 * e1.length() * e2.length() && len > 0.0) {
        return None;
    }
    Some(e1.length() * e2.length() >= f32::MAX as f64)
}

impl Scene {
    /// An empty scene.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a material and returns its index.
    pub fn add_material(&mut self, material: Material) -> u32 {
        self.materials.push(material);
        (self.materials.len() - 1) as u32
    }

    /// Adds a texture and returns its index (for [`crate::TextureRef`]).
    pub fn add_texture(&mut self, texture: Texture) -> usize {
        self.textures.push(texture);
        self.textures.len() - 1
    }

    /// Sets (or clears) the scene's own camera.
    pub fn set_camera(&mut self, camera: Option<CameraSpec>) {
        self.camera = camera;
    }

    /// Records a warning to be shown with the bake (e.g. an ignored extension).
    pub fn warn(&mut self, message: impl Into<String>) {
        self.warnings.push(message.into());
    }

    /// Adds the triangles of `mesh`, transformed by `transform` into world space. Degenerate
    /// triangles (zero area) are skipped and counted; non-finite positions and out-of-range
    /// indices are errors. Returns the number of triangles added.
    pub fn add_mesh(&mut self, mesh: &MeshData<'_>, transform: Mat4) -> Result<usize, BakeError> {
        if mesh.material as usize >= self.materials.len() {
            return Err(BakeError::InvalidSetting(format!(
                "mesh {:?} uses material {} but the scene has {}",
                mesh.name,
                mesh.material,
                self.materials.len()
            )));
        }
        let world: Vec<Vec3> = mesh
            .positions
            .iter()
            .map(|p| transform.transform_point3(*p))
            .collect();
        if let Some((vertex, p)) = world.iter().enumerate().find(|(_, p)| !p.is_finite()) {
            let src = mesh.positions[vertex];
            return Err(BakeError::NonFiniteVertex {
                mesh: mesh.name.to_string(),
                vertex,
                value: if src.is_finite() {
                    p.to_array()
                } else {
                    src.to_array()
                },
            });
        }
        let normal_matrix = Mat3::from_mat4(transform).inverse().transpose();
        let n = world.len();
        let normals = mesh.normals.filter(|v| v.len() == n);
        let uvs = mesh.uvs.filter(|v| v.len() == n);
        let count = match mesh.indices {
            Some(ix) => ix.len() / 3,
            None => n / 3,
        };
        let mut added = 0;
        for t in 0..count {
            let idx = match mesh.indices {
                Some(ix) => [ix[3 * t], ix[3 * t + 1], ix[3 * t + 2]],
                None => [3 * t as u32, 3 * t as u32 + 1, 3 * t as u32 + 2],
            };
            if let Some(&bad) = idx.iter().find(|&&i| i as usize >= n) {
                return Err(BakeError::BadIndex {
                    mesh: mesh.name.to_string(),
                    index: bad,
                    vertices: n,
                });
            }
            let p = idx.map(|i| world[i as usize]);
            let (e1, e2) = (p[1] - p[0], p[2] - p[0]);
            let cross = e1.cross(e2);
            let len = cross.length();
            let area_ok = len > 1e-6 * e1.length() * e2.length() && len > f32::MIN_POSITIVE;
            if !area_ok {
                match area_out_of_f32(p) {
                    Some(true) => self.skipped_too_large += 1,
                    Some(false) => self.skipped_too_small += 1,
                    None => self.skipped_degenerate += 1,
                }
                continue;
            }
            let face = cross / len;
            let nrm = idx.map(|i| {
                normals
                    .map(|v| (normal_matrix * v[i as usize]).normalize_or_zero())
                    .filter(|v| v.is_finite() && *v != Vec3::ZERO)
                    .unwrap_or(face)
            });
            let uv = idx.map(|i| {
                uvs.map(|v| v[i as usize])
                    .filter(|v| v.is_finite())
                    .unwrap_or(Vec2::ZERO)
            });
            self.positions.push(p);
            self.normals.push(nrm);
            self.uvs.push(uv);
            self.material.push(mesh.material);
            added += 1;
        }
        Ok(added)
    }

    /// The scene with every vertex, normal and the camera transformed by `m` (which may
    /// mirror).
    pub fn transformed(&self, m: Mat4) -> Self {
        let nm = Mat3::from_mat4(m).inverse().transpose();
        let mut out = self.clone();
        for tri in &mut out.positions {
            *tri = tri.map(|p| m.transform_point3(p));
        }
        for tri in &mut out.normals {
            *tri = tri.map(|n| (nm * n).normalize_or_zero());
        }
        out.camera = self.camera.map(|c| CameraSpec {
            eye: m.transform_point3(c.eye),
            target: m.transform_point3(c.target),
            up: m.transform_vector3(c.up),
            fov_deg: c.fov_deg,
        });
        out
    }

    /// The world-space triangles (the ones the baker traces).
    pub fn triangles(&self) -> &[[Vec3; 3]] {
        &self.positions
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.positions.len()
    }

    /// Number of degenerate triangles skipped while loading.
    pub fn skipped_degenerate(&self) -> usize {
        self.skipped_degenerate
    }

    /// The triangles skipped while loading, and why: degenerate ones, and those whose area
    /// overflows or underflows f32 (a scene too large or too small, not a degenerate one).
    /// Empty when none were skipped.
    pub fn skipped_summary(&self) -> String {
        let mut parts = Vec::new();
        if self.skipped_degenerate > 0 {
            parts.push(format!(
                "{} degenerate triangles skipped",
                self.skipped_degenerate
            ));
        }
        if self.skipped_too_large > 0 {
            parts.push(format!(
                "{} triangles skipped whose area overflows f32 (the scene is too large: scale \
                 it down)",
                self.skipped_too_large
            ));
        }
        if self.skipped_too_small > 0 {
            parts.push(format!(
                "{} triangles skipped whose area underflows f32 (the scene is too small: scale \
                 it up)",
                self.skipped_too_small
            ));
        }
        parts.join("; ")
    }

    /// Warnings collected while loading (ignored extensions, missing textures, ...).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// The materials, indexed by the triangles' material index.
    pub fn materials(&self) -> &[Material] {
        &self.materials
    }

    /// The textures the materials refer to.
    pub fn textures(&self) -> &[Texture] {
        &self.textures
    }

    /// The scene's own camera, if it has one.
    pub fn camera(&self) -> Option<&CameraSpec> {
        self.camera.as_ref()
    }

    /// Axis-aligned bounds `(min, max)` of all triangles (`None` for an empty scene).
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        let mut it = self.positions.iter().flatten();
        let first = *it.next()?;
        Some(it.fold((first, first), |(lo, hi), p| (lo.min(*p), hi.max(*p))))
    }
}

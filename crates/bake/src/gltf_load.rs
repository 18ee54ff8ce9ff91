//! glTF 2.0 loading (`.gltf` + `.bin` + images, or `.glb`) through the `gltf` crate: the whole
//! node hierarchy with transforms, indexed and non-indexed triangles (lists, strips, fans),
//! normals (flat where absent), base colour and metallic-roughness factors and textures
//! (with `KHR_texture_transform`), and the first camera met in the scene's node order.
//!
//! Extensions the engine cannot honour (`KHR_lights_punctual` lights, sheen, transmission,
//! emission, variants) are ignored with a warning, never an error; morph targets and skins are
//! ignored (the bind pose is baked).

use std::collections::HashMap;
use std::path::Path;

use glam::{Mat4, Vec2, Vec3};
use gltf::Semantic;
use gltf::accessor::{DataType, Dimensions};
use gltf::image::Format;

use crate::camera::CameraSpec;
use crate::error::BakeError;
use crate::gltf_files::{Budget, LoadOptions, MAX_FILE_BYTES, read_regular, resolve};
use crate::material::{Material, Texture, TextureRef, UvTransform};
use crate::scene::{MeshData, Scene};

/// Extensions whose effect on a static bake relight reproduces.
const HONOURED: &[&str] = &["KHR_texture_transform"];

/// Loads a `.gltf` or `.glb` scene whose external files lie in its folder
/// ([`load_scene_with`] with the default [`LoadOptions`]).
pub fn load_scene(path: &Path) -> Result<Scene, BakeError> {
    load_scene_with(path, LoadOptions::default())
}

/// Loads a `.gltf` or `.glb` scene, reaching its external buffers and images as `options`
/// allow (see [`crate::gltf_files`] for the limits).
pub fn load_scene_with(path: &Path, options: LoadOptions) -> Result<Scene, BakeError> {
    let mut budget = Budget::default();
    let bytes =
        read_regular(path, None, MAX_FILE_BYTES, &mut budget).map_err(|source| BakeError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    if let Some(v) = gltf1_version(&bytes) {
        return Err(BakeError::Gltf {
            path: path.to_path_buf(),
            message: format!(
                "it is glTF {v}, and only glTF 2.0 is supported (convert it, e.g. with a \
                 glTF 1.0 → 2.0 converter)"
            ),
        });
    }
    // gltf 1.4 subtracts the 12-byte header from the GLB's declared length unchecked (a panic
    // in builds with overflow checks): check the header first.
    if bytes.starts_with(b"glTF") {
        let declared = bytes
            .get(8..12)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize);
        if declared.is_none_or(|n| n < 12 || n > bytes.len()) {
            return Err(BakeError::Gltf {
                path: path.to_path_buf(),
                message: format!(
                    "the GLB header declares {} bytes but the file has {}",
                    declared.map_or("no length".to_string(), |n| n.to_string()),
                    bytes.len()
                ),
            });
        }
    }
    let invalid = |message: String| BakeError::Gltf {
        path: path.to_path_buf(),
        message,
    };
    let gltf::Gltf { document, blob } =
        gltf::Gltf::from_slice_without_validation(&bytes).map_err(|e| invalid(e.to_string()))?;
    // gltf-json 1.4's validation indexes a primitive's POSITION accessor unchecked (a panic on a
    // dangling index): check every attribute's index before validating.
    let root = document.as_json();
    for (m, mesh) in root.meshes.iter().enumerate() {
        for prim in &mesh.primitives {
            for (semantic, index) in &prim.attributes {
                if index.value() >= root.accessors.len() {
                    return Err(invalid(format!(
                        "mesh {m}: attribute {semantic:?} refers to accessor {} but the file has {}",
                        index.value(),
                        root.accessors.len()
                    )));
                }
            }
        }
    }
    let document =
        gltf::Document::from_json(document.into_json()).map_err(|e| invalid(e.to_string()))?;
    let base = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or_else(|| Path::new("."));
    let mut blob = blob;
    let mut buffers = Vec::new();
    for buffer in document.buffers() {
        let missing = |message: String| BakeError::MissingBuffer {
            path: path.to_path_buf(),
            index: buffer.index(),
            message,
        };
        let file = match buffer.source() {
            gltf::buffer::Source::Uri(uri) => resolve(uri, base, options).map_err(missing)?,
            gltf::buffer::Source::Bin => None,
        };
        let data = match file {
            Some(file) => {
                let want = buffer.length() as u64;
                let mut bytes = read_regular(&file, Some(want), MAX_FILE_BYTES, &mut budget)
                    .map_err(|e| missing(format!("{}: {e}", file.display())))?;
                // As the gltf importer does: the data is padded to a multiple of 4 bytes.
                bytes.resize(bytes.len().next_multiple_of(4), 0);
                gltf::buffer::Data(bytes)
            }
            None => {
                gltf::buffer::Data::from_source_and_blob(buffer.source(), Some(base), &mut blob)
                    .map_err(|e| missing(e.to_string()))?
            }
        };
        if data.len() < buffer.length() {
            return Err(BakeError::MissingBuffer {
                path: path.to_path_buf(),
                index: buffer.index(),
                message: format!("{} bytes, {} declared", data.len(), buffer.length()),
            });
        }
        buffers.push(data);
    }

    let mut scene = Scene::new();
    for ext in document.extensions_used() {
        if !HONOURED.contains(&ext) {
            scene.warn(format!("glTF extension {ext} is ignored"));
        }
    }
    let mut textures = TextureCache {
        base,
        buffers: &buffers,
        map: HashMap::new(),
        options,
        budget,
    };
    for m in document.materials() {
        let material = convert_material(&m, &document, &mut textures, &mut scene);
        scene.add_material(material);
    }
    let default_material = scene.add_material(Material {
        name: "glTF default".into(),
        ..Material::metal_rough([1.0; 3], 1.0, 1.0)
    });

    let roots: Vec<gltf::Node<'_>> = match document
        .default_scene()
        .or_else(|| document.scenes().next())
    {
        Some(s) => s.nodes().collect(),
        None => {
            let children: std::collections::HashSet<usize> = document
                .nodes()
                .flat_map(|n| n.children().map(|c| c.index()).collect::<Vec<_>>())
                .collect();
            document
                .nodes()
                .filter(|n| !children.contains(&n.index()))
                .collect()
        }
    };
    let mut camera = None;
    let mut stack: Vec<(gltf::Node<'_>, Mat4, usize)> = roots
        .into_iter()
        .rev()
        .map(|n| (n, Mat4::IDENTITY, 0))
        .collect();
    while let Some((node, parent, depth)) = stack.pop() {
        let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        if camera.is_none()
            && let Some(cam) = node.camera()
        {
            match cam.projection() {
                gltf::camera::Projection::Perspective(p) => {
                    camera = Some((world, p.yfov().to_degrees()));
                }
                gltf::camera::Projection::Orthographic(_) => {
                    scene.warn("orthographic camera ignored; framing automatically");
                }
            }
        }
        if let Some(mesh) = node.mesh() {
            add_mesh(&mut scene, path, &mesh, &buffers, world, default_material)?;
        }
        if depth < 256 {
            for child in node.children().collect::<Vec<_>>().into_iter().rev() {
                stack.push((child, world, depth + 1));
            }
        }
    }
    let skipped = scene.skipped_summary();
    if scene.triangle_count() == 0 {
        return Err(BakeError::NoTriangles {
            detail: if skipped.is_empty() {
                format!("{} has no triangle primitives", path.display())
            } else {
                format!("{}: {skipped}", path.display())
            },
        });
    }
    if !skipped.is_empty() {
        scene.warn(skipped);
    }
    if let (Some((world, fov)), Some((lo, hi))) = (camera, scene.bounds()) {
        let eye = world.transform_point3(Vec3::ZERO);
        let forward = world.transform_vector3(-Vec3::Z).normalize_or_zero();
        let up = world.transform_vector3(Vec3::Y).normalize_or_zero();
        let centre = 0.5 * (lo + hi);
        let dist = forward.dot(centre - eye).max(1e-3 * (hi - lo).length());
        if forward != Vec3::ZERO && eye.is_finite() && fov.is_finite() {
            scene.set_camera(Some(CameraSpec {
                eye,
                target: eye + forward * dist,
                up,
                fov_deg: fov,
            }));
        }
    }
    Ok(scene)
}

struct TextureCache<'a> {
    base: &'a Path,
    buffers: &'a [gltf::buffer::Data],
    map: HashMap<(usize, bool), Option<usize>>,
    options: LoadOptions,
    budget: Budget,
}

impl TextureCache<'_> {
    fn get(&mut self, image: gltf::Image<'_>, srgb: bool, scene: &mut Scene) -> Option<usize> {
        let key = (image.index(), srgb);
        if let Some(t) = self.map.get(&key) {
            return *t;
        }
        let loaded = self
            .decode(image.source())
            .and_then(|d| to_texture(&d, srgb).ok_or_else(|| "bad pixel data".to_string()));
        let t = match loaded {
            Ok(tex) => Some(scene.add_texture(tex)),
            Err(e) => {
                scene.warn(format!(
                    "image {} cannot be loaded ({e}); using the material factor",
                    image.index()
                ));
                None
            }
        };
        self.map.insert(key, t);
        t
    }
}

impl TextureCache<'_> {
    /// Reads and decodes an image as the gltf importer does (PNG or JPEG, told by the MIME
    /// type or else the URI's extension), a file through [`read_regular`] and a buffer view
    /// only within its buffer.
    fn decode(&mut self, source: gltf::image::Source<'_>) -> Result<gltf::image::Data, String> {
        use image::ImageFormat::{Jpeg, Png};
        let (bytes, mime, uri) = match source {
            gltf::image::Source::Uri { uri, mime_type } => {
                let Some(file) = resolve(uri, self.base, self.options)? else {
                    return gltf::image::Data::from_source(source, Some(self.base), self.buffers)
                        .map_err(|e| e.to_string());
                };
                let bytes = read_regular(&file, None, MAX_FILE_BYTES, &mut self.budget)
                    .map_err(|e| format!("{}: {e}", file.display()))?;
                (std::borrow::Cow::Owned(bytes), mime_type, Some(uri))
            }
            gltf::image::Source::View { view, mime_type } => {
                let data = self
                    .buffers
                    .get(view.buffer().index())
                    .map(|d| d.0.as_slice());
                let end = view.offset().checked_add(view.length());
                let Some(bytes) = data.zip(end).and_then(|(d, end)| d.get(view.offset()..end))
                else {
                    return Err(format!(
                        "buffer view {} lies outside its buffer",
                        view.index()
                    ));
                };
                (std::borrow::Cow::Borrowed(bytes), Some(mime_type), None)
            }
        };
        let format = match mime {
            Some("image/png") => Png,
            Some("image/jpeg") => Jpeg,
            Some(m) => return Err(format!("unsupported image encoding {m:?}")),
            None => match uri.and_then(|u| u.rsplit('.').next()) {
                Some("png") => Png,
                Some("jpg" | "jpeg") => Jpeg,
                _ => return Err("unsupported image encoding (no MIME type or extension)".into()),
            },
        };
        let img = image::load_from_memory_with_format(&bytes, format).map_err(|e| e.to_string())?;
        image_data(img)
    }
}

/// The gltf importer's [`gltf::image::Data`] of a decoded image.
fn image_data(img: image::DynamicImage) -> Result<gltf::image::Data, String> {
    use image::DynamicImage as D;
    let format = match &img {
        D::ImageLuma8(_) => Format::R8,
        D::ImageLumaA8(_) => Format::R8G8,
        D::ImageRgb8(_) => Format::R8G8B8,
        D::ImageRgba8(_) => Format::R8G8B8A8,
        D::ImageLuma16(_) => Format::R16,
        D::ImageLumaA16(_) => Format::R16G16,
        D::ImageRgb16(_) => Format::R16G16B16,
        D::ImageRgba16(_) => Format::R16G16B16A16,
        D::ImageRgb32F(_) => Format::R32G32B32FLOAT,
        D::ImageRgba32F(_) => Format::R32G32B32A32FLOAT,
        other => return Err(format!("unsupported pixel format {:?}", other.color())),
    };
    let (width, height) = (img.width(), img.height());
    Ok(gltf::image::Data {
        pixels: img.into_bytes(),
        format,
        width,
        height,
    })
}

/// The version of a glTF 1.0 file (a GLB of version 1, or JSON whose `asset.version` is
/// `1.x`), which the `gltf` crate would misread as an empty 2.0 scene.
fn gltf1_version(bytes: &[u8]) -> Option<String> {
    if let Some(v) = bytes.strip_prefix(b"glTF").and_then(|b| b.get(..4)) {
        let v = u32::from_le_bytes([v[0], v[1], v[2], v[3]]);
        return (v == 1).then(|| "1.0 (binary)".to_string());
    }
    let json: serde_json::Value = serde_json::from_slice(bytes).ok()?;
    let v = json.get("asset")?.get("version")?;
    let v = v
        .as_str()
        .map(str::to_string)
        .unwrap_or_else(|| v.to_string());
    (v.split('.').next() == Some("1")).then_some(v)
}

fn to_texture(d: &gltf::image::Data, srgb: bool) -> Option<Texture> {
    let n = d.width as usize * d.height as usize;
    let (channels, bytes) = match d.format {
        Format::R8 => (1, 1),
        Format::R8G8 => (2, 1),
        Format::R8G8B8 => (3, 1),
        Format::R8G8B8A8 => (4, 1),
        Format::R16 => (1, 2),
        Format::R16G16 => (2, 2),
        Format::R16G16B16 => (3, 2),
        Format::R16G16B16A16 => (4, 2),
        Format::R32G32B32FLOAT => (3, 4),
        Format::R32G32B32A32FLOAT => (4, 4),
    };
    if d.pixels.len() < n * channels * bytes {
        return None;
    }
    let value = |i: usize| -> u8 {
        let b = &d.pixels[i * bytes..(i + 1) * bytes];
        match bytes {
            1 => b[0],
            2 => (u16::from_ne_bytes([b[0], b[1]]) >> 8) as u8,
            _ => (f32::from_ne_bytes([b[0], b[1], b[2], b[3]]).clamp(0.0, 1.0) * 255.0 + 0.5) as u8,
        }
    };
    let rgba = (0..n)
        .map(|p| {
            let c = |k: usize| value(p * channels + k);
            match channels {
                1 => [c(0), c(0), c(0), 255],
                2 => [c(0), c(0), c(0), c(1)],
                3 => [c(0), c(1), c(2), 255],
                _ => [c(0), c(1), c(2), c(3)],
            }
        })
        .collect();
    Texture::new(d.width, d.height, rgba, srgb)
}

fn texture_ref(
    info: Option<gltf::texture::Info<'_>>,
    srgb: bool,
    textures: &mut TextureCache<'_>,
    scene: &mut Scene,
    material: &str,
) -> Option<TextureRef> {
    let info = info?;
    let tr = info.texture_transform();
    let set = tr
        .as_ref()
        .and_then(|t| t.tex_coord())
        .unwrap_or(info.tex_coord());
    if set != 0 {
        scene.warn(format!(
            "material {material:?}: texture uses TEXCOORD_{set}; TEXCOORD_0 is used instead"
        ));
    }
    let transform = tr
        .map(|t| UvTransform {
            offset: t.offset(),
            rotation: t.rotation(),
            scale: t.scale(),
        })
        .unwrap_or_default();
    let texture = textures.get(info.texture().source(), srgb, scene)?;
    Some(TextureRef { texture, transform })
}

fn convert_material(
    m: &gltf::Material<'_>,
    _doc: &gltf::Document,
    textures: &mut TextureCache<'_>,
    scene: &mut Scene,
) -> Material {
    let name = m
        .name()
        .map(str::to_string)
        .unwrap_or_else(|| format!("material {}", m.index().unwrap_or(0)));
    let pbr = m.pbr_metallic_roughness();
    let f = pbr.base_color_factor();
    Material {
        base_color_texture: texture_ref(pbr.base_color_texture(), true, textures, scene, &name),
        metallic_roughness_texture: texture_ref(
            pbr.metallic_roughness_texture(),
            false,
            textures,
            scene,
            &name,
        ),
        base_color: [f[0], f[1], f[2]],
        metallic: pbr.metallic_factor(),
        roughness: pbr.roughness_factor(),
        specular: 1.0,
        name,
    }
}

/// Checks an accessor before the `gltf` reader touches it: the reader asserts (or hits
/// `unreachable!`) on a type it does not expect, on a stride shorter than an element and on an
/// empty accessor, and silently misreads a wrong element size in release builds. Sparse
/// accessors are refused (not supported).
fn check_accessor(
    path: &Path,
    mesh: &str,
    what: &str,
    acc: &gltf::Accessor<'_>,
    dims: &[Dimensions],
    types: &[DataType],
) -> Result<(), BakeError> {
    let bad = |m: String| {
        Err(BakeError::Gltf {
            path: path.to_path_buf(),
            message: format!("{mesh}: {what} (accessor {}) {m}", acc.index()),
        })
    };
    if !dims.contains(&acc.dimensions()) || !types.contains(&acc.data_type()) {
        return bad(format!(
            "is {:?} of {:?}, expected {dims:?} of {types:?}",
            acc.dimensions(),
            acc.data_type()
        ));
    }
    if acc.sparse().is_some() {
        return bad("is a sparse accessor, which is not supported".into());
    }
    if acc.count() == 0 {
        return bad("has no elements".into());
    }
    let Some(view) = acc.view() else {
        return bad("has no buffer view".into());
    };
    let size = acc.size();
    let stride = view.stride().unwrap_or(size);
    if stride < size {
        return bad(format!(
            "has a byte stride of {stride}, less than its {size}-byte elements"
        ));
    }
    let end = acc.offset() as u128 + stride as u128 * (acc.count() as u128 - 1) + size as u128;
    if end > view.length() as u128 {
        return bad(format!(
            "ends at byte {end} of a {}-byte buffer view",
            view.length()
        ));
    }
    Ok(())
}

fn add_mesh(
    scene: &mut Scene,
    path: &Path,
    mesh: &gltf::Mesh<'_>,
    buffers: &[gltf::buffer::Data],
    world: Mat4,
    default_material: u32,
) -> Result<(), BakeError> {
    let name = mesh
        .name()
        .map(str::to_string)
        .unwrap_or_else(|| format!("mesh {}", mesh.index()));
    for prim in mesh.primitives() {
        let Some(pos_acc) = prim.get(&Semantic::Positions) else {
            scene.warn(format!("{name}: primitive without positions skipped"));
            continue;
        };
        let float3 = (&[Dimensions::Vec3][..], &[DataType::F32][..]);
        check_accessor(path, &name, "POSITION", &pos_acc, float3.0, float3.1)?;
        if let Some(a) = prim.get(&Semantic::Normals) {
            check_accessor(path, &name, "NORMAL", &a, float3.0, float3.1)?;
        }
        if let Some(a) = prim.get(&Semantic::TexCoords(0)) {
            let types = [DataType::F32, DataType::U8, DataType::U16];
            check_accessor(path, &name, "TEXCOORD_0", &a, &[Dimensions::Vec2], &types)?;
        }
        if let Some(a) = prim.indices() {
            let types = [DataType::U8, DataType::U16, DataType::U32];
            check_accessor(path, &name, "indices", &a, &[Dimensions::Scalar], &types)?;
        }
        let reader = prim.reader(|b| buffers.get(b.index()).map(|d| d.0.as_slice()));
        let Some(positions) = reader.read_positions() else {
            return Err(BakeError::Gltf {
                path: path.to_path_buf(),
                message: format!("{name}: the POSITION data cannot be read from its buffer"),
            });
        };
        let positions: Vec<Vec3> = positions.map(Vec3::from_array).collect();
        let normals: Option<Vec<Vec3>> = reader
            .read_normals()
            .map(|n| n.map(Vec3::from_array).collect());
        let uvs: Option<Vec<Vec2>> = reader
            .read_tex_coords(0)
            .map(|t| t.into_f32().map(Vec2::from_array).collect());
        let raw: Vec<u32> = match reader.read_indices() {
            Some(ix) => ix.into_u32().collect(),
            None => (0..positions.len() as u32).collect(),
        };
        let indices: Vec<u32> = match prim.mode() {
            gltf::mesh::Mode::Triangles => raw,
            gltf::mesh::Mode::TriangleStrip => (2..raw.len())
                .flat_map(|i| {
                    if i % 2 == 0 {
                        [raw[i - 2], raw[i - 1], raw[i]]
                    } else {
                        [raw[i - 1], raw[i - 2], raw[i]]
                    }
                })
                .collect(),
            gltf::mesh::Mode::TriangleFan => (2..raw.len())
                .flat_map(|i| [raw[0], raw[i - 1], raw[i]])
                .collect(),
            mode => {
                scene.warn(format!(
                    "{name}: {mode:?} primitive skipped (not triangles)"
                ));
                continue;
            }
        };
        let material = prim
            .material()
            .index()
            .map(|i| i as u32)
            .unwrap_or(default_material);
        scene.add_mesh(
            &MeshData {
                name: &name,
                positions: &positions,
                normals: normals.as_deref(),
                uvs: uvs.as_deref(),
                indices: Some(&indices),
                material,
            },
            world,
        )?;
    }
    Ok(())
}

//! `cargo run --release -- <corpus dir>` writes small valid `.hdr` and `.exr` env maps into
//! `<corpus dir>/env_hdr` and `<corpus dir>/env_exr`: lat-long (2:1) and cross (4:3) shapes,
//! every EXR compression the `exr` crate writes, f16/f32/u32 samples, scan lines and tiles,
//! line orders, an extra layer, an image without RGB channels (which the loader refuses), and
//! one header holding every standard attribute and a custom attribute of every value type.

use std::path::Path;

use exr::prelude::*;

fn value(x: usize, y: usize, c: usize) -> f32 {
    // Flat rows (so run-length and zip blocks do compress), a gradient band and one bright
    // texel; all finite and non-negative.
    if (x, y) == (1, 1) {
        return 400.0 + c as f32;
    }
    if y % 4 != 3 {
        return 0.5 + 0.25 * c as f32;
    }
    0.25 + 0.1 * c as f32 + 0.05 * x as f32 + 0.02 * y as f32
}

fn channel(name: &str, w: usize, h: usize, c: usize, kind: u8) -> AnyChannel<FlatSamples> {
    let v: Vec<f32> = (0..w * h).map(|i| value(i % w, i / w, c)).collect();
    let samples = match kind {
        0 => FlatSamples::F32(v),
        1 => FlatSamples::F16(v.into_iter().map(f16::from_f32).collect()),
        _ => FlatSamples::U32(v.into_iter().map(|x| x as u32).collect()),
    };
    AnyChannel::new(name, samples)
}

fn layer(
    w: usize,
    h: usize,
    names: &[&str],
    kind: u8,
    encoding: Encoding,
    layer_name: Option<&str>,
) -> Layer<AnyChannels<FlatSamples>> {
    let channels: SmallVec<[AnyChannel<FlatSamples>; 4]> = names
        .iter()
        .enumerate()
        .map(|(c, n)| channel(n, w, h, c, kind))
        .collect();
    let attributes = match layer_name {
        Some(n) => LayerAttributes::named(n),
        None => LayerAttributes::default(),
    };
    Layer::new((w, h), attributes, encoding, AnyChannels::sort(channels))
}

fn write_exr(dir: &Path, name: &str, layers: Vec<Layer<AnyChannels<FlatSamples>>>) {
    let image = Image::from_layers(
        ImageAttributes::new(IntegerBounds::from_dimensions((1, 1))),
        layers,
    );
    let path = dir.join(name);
    // Image::from_layers wants the display window to cover the layers; the writer recomputes
    // it from the first layer when it is too small.
    match image.write().to_file(&path) {
        Ok(()) => println!("{}", path.display()),
        Err(e) => println!("skipped {name}: {e}"),
    }
}

/// The attribute seed's key code `perforations_per_frame`, which exr's writer drops (see
/// [`canonical_header`]).
const PERFORATIONS_PER_FRAME: i32 = 4;

/// An 8×4 RGB scan-line image whose header carries every standard attribute the `exr` crate
/// names (each with the type it expects) and a custom attribute of every other value type (the
/// writer keeps time codes and chromaticities to the image's shared attributes), so that
/// the fuzzer starts with every arm of the header parser's attribute match reached.
fn write_all_attributes(dir: &Path, name: &str) {
    use exr::meta::attribute::{
        AttributeValue as V, Chromaticities, EnvironmentMap, FloatRect, KeyCode, Preview, TimeCode,
    };
    let mut layer = layer(
        8,
        4,
        &["R", "G", "B"],
        1,
        Encoding {
            compression: Compression::ZIP1,
            blocks: Blocks::ScanLines,
            line_order: LineOrder::Increasing,
        },
        Some("all"),
    );
    let a = &mut layer.attributes;
    let text = |s: &str| Text::from(s);
    a.white_luminance = Some(1.0);
    a.adopted_neutral = Some(Vec2(0.3127, 0.329));
    a.rendering_transform_name = Some(text("rt"));
    a.look_modification_transform_name = Some(text("lm"));
    a.horizontal_density = Some(72.0);
    a.owner = Some(text("o"));
    a.comments = Some(text("c"));
    a.capture_date = Some(text("2026:12:15 00:00:00"));
    a.utc_offset = Some(0.0);
    a.longitude = Some(1.0);
    a.latitude = Some(2.0);
    a.altitude = Some(3.0);
    a.focus = Some(4.0);
    a.exposure = Some(0.01);
    a.aperture = Some(2.8);
    a.iso_speed = Some(100.0);
    a.environment_map = Some(EnvironmentMap::LatitudeLongitude);
    a.film_key_code = Some(KeyCode {
        film_manufacturer_code: 1,
        film_type: 2,
        film_roll_prefix: 3,
        count: 4,
        perforation_offset: 5,
        perforations_per_frame: PERFORATIONS_PER_FRAME,
        perforations_per_count: 64,
    });
    a.wrap_mode_name = Some(text("periodic,clamp"));
    a.frames_per_second = Some((24, 1));
    a.multi_view_names = Some(vec![text("left"), text("right")]);
    let mut m4 = [0.0f32; 16];
    for k in 0..4 {
        m4[5 * k] = 1.0;
    }
    a.world_to_camera = Some(m4);
    a.world_to_normalized_device = Some(m4);
    a.deep_image_state = Some((1, 2));
    a.original_data_window = Some(IntegerBounds::from_dimensions((8, 4)));
    a.preview = Some(Preview {
        size: Vec2(1, 1),
        pixel_data: vec![1, 2, 3, 4],
    });
    a.view_name = Some(text("left"));
    a.software_name = Some(text("seedgen"));
    a.near_clip_plane = Some(0.1);
    a.far_clip_plane = Some(100.0);
    a.horizontal_field_of_view = Some(90.0);
    a.vertical_field_of_view = Some(45.0);
    let custom = [
        (
            "cBox2i",
            V::IntegerBounds(IntegerBounds::from_dimensions((2, 2))),
        ),
        (
            "cBox2f",
            V::FloatRect(FloatRect {
                min: Vec2(0.0, 0.0),
                max: Vec2(1.0, 1.0),
            }),
        ),
        ("cDouble", V::F64(0.5)),
        ("cFloat", V::F32(0.5)),
        ("cInt", V::I32(-1)),
        ("cRational", V::Rational((-3, 4))),
        ("cV2i", V::IntVec2(Vec2(1, 2))),
        ("cV2f", V::FloatVec2(Vec2(1.0, 2.0))),
        ("cV3i", V::IntVec3((1, 2, 3))),
        ("cV3f", V::FloatVec3((1.0, 2.0, 3.0))),
        (
            "cM33f",
            V::Matrix3x3([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
        ),
        ("cM44f", V::Matrix4x4(m4)),
        ("cString", V::Text(text("s"))),
        ("cStrings", V::TextVector(vec![text("a"), text("bc")])),
        ("cEnvmap", V::EnvironmentMap(EnvironmentMap::Cube)),
        ("cLineOrder", V::LineOrder(LineOrder::Decreasing)),
        ("cCompression", V::Compression(Compression::PIZ)),
        (
            "cBytes",
            V::Bytes {
                type_hint: text("hint"),
                bytes: [1u8, 2, 3].into_iter().collect(),
            },
        ),
        (
            "cCustom",
            V::Custom {
                kind: text("myType"),
                bytes: [9u8, 8].into_iter().collect(),
            },
        ),
    ];
    for (name, value) in custom {
        a.other.insert(text(name), value);
    }
    let mut image = Image::from_layers(
        ImageAttributes::new(IntegerBounds::from_dimensions((8, 4))),
        vec![layer],
    );
    image.attributes.chromaticities = Some(Chromaticities {
        red: Vec2(0.64, 0.33),
        green: Vec2(0.3, 0.6),
        blue: Vec2(0.15, 0.06),
        white: Vec2(0.3127, 0.329),
    });
    image.attributes.time_code = Some(TimeCode {
        hours: 1,
        minutes: 2,
        seconds: 3,
        frame: 4,
        ..TimeCode::default()
    });
    let mut file = std::io::Cursor::new(Vec::new());
    image
        .write()
        .to_buffered(&mut file)
        .expect("write the attribute seed");
    let file = canonical_header(file.into_inner(), PERFORATIONS_PER_FRAME);
    // Read back the way the loader reads (pedantic: an attribute that does not decode is an
    // error).
    exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(&file), true)
        .expect("the attribute seed reads back");
    let path = dir.join(name);
    std::fs::write(&path, file).expect("write seed");
    println!("{}", path.display());
}

/// The written file in a reproducible form, readable by exr: its header's attributes sorted
/// by name (exr writes the custom ones in the order of a `HashMap` with a random hash seed,
/// so two runs of `seedgen` wrote different bytes), and the key code made the seven integers
/// the format defines (exr 1.74 writes six, leaving out `perforations_per_frame`, but reads
/// seven, so its own file does not read back), with the offset table's chunk offsets moved
/// by the four bytes the header grew. `file` is a single-part file with a key code.
fn canonical_header(file: Vec<u8>, perforations_per_frame: i32) -> Vec<u8> {
    let cstr = |at: usize| at + file[at..].iter().position(|&b| b == 0).expect("NUL") + 1;
    let int = |at: usize| i32::from_le_bytes(file[at..at + 4].try_into().unwrap());
    // (name, type, value) of every attribute.
    let mut attributes: Vec<(&[u8], &[u8], Vec<u8>)> = Vec::new();
    let mut at = 8;
    while file[at] != 0 {
        let ty = cstr(at);
        let size_at = cstr(ty);
        let end = size_at + 4 + int(size_at) as usize;
        attributes.push((
            &file[at..ty],
            &file[ty..size_at],
            file[size_at + 4..end].to_vec(),
        ));
        at = end;
    }
    let table = at + 1;
    let mut chunks = None;
    let mut grew = 0;
    for (name, ty, value) in &mut attributes {
        match (&name[..], &ty[..]) {
            (_, b"keycode\0") => {
                assert_eq!(value.len(), 24, "exr's key code is six integers");
                // film manufacturer code, film type, roll prefix, count, perforation offset,
                // then the missing perforations per frame, then perforations per count.
                value.splice(20..20, perforations_per_frame.to_le_bytes());
                grew += 4;
            }
            (b"chunkCount\0", b"int\0") => {
                chunks = Some(i32::from_le_bytes(value[..].try_into().unwrap()) as usize)
            }
            _ => {}
        }
    }
    assert_eq!(grew, 4, "one key code");
    let chunks = chunks.expect("a chunk count");
    attributes.sort_by(|a, b| a.0.cmp(b.0));
    let mut out = file[..8].to_vec();
    for (name, ty, value) in &attributes {
        out.extend(*name);
        out.extend(*ty);
        out.extend((value.len() as i32).to_le_bytes());
        out.extend(value);
    }
    out.push(0);
    for k in 0..chunks {
        let at = table + 8 * k;
        let offset = u64::from_le_bytes(file[at..at + 8].try_into().unwrap());
        out.extend((offset + grew).to_le_bytes());
    }
    out.extend(&file[table + 8 * chunks..]);
    out
}

fn write_hdr(dir: &Path, name: &str, w: usize, h: usize) {
    let px: Vec<image::Rgb<f32>> = (0..w * h)
        .map(|i| image::Rgb([0, 1, 2].map(|c| value(i % w, i / w, c))))
        .collect();
    let path = dir.join(name);
    let file = std::fs::File::create(&path).expect("create hdr");
    image::codecs::hdr::HdrEncoder::new(file)
        .encode(&px, w, h)
        .expect("encode hdr");
    println!("{}", path.display());
}

fn main() {
    let root = std::env::args()
        .nth(1)
        .expect("usage: seedgen <corpus dir>");
    let root = Path::new(&root);
    let hdr = root.join("env_hdr");
    let exr_dir = root.join("env_exr");
    std::fs::create_dir_all(&hdr).expect("mkdir");
    std::fs::create_dir_all(&exr_dir).expect("mkdir");

    // HDR: width < 8 is written flat, 8 ≤ width is run-length encoded.
    write_hdr(&hdr, "latlong_4x2_flat.hdr", 4, 2);
    write_hdr(&hdr, "latlong_16x8_rle.hdr", 16, 8);
    write_hdr(&hdr, "cross_16x12_rle.hdr", 16, 12);

    let rgb = ["R", "G", "B"];
    let rgba = ["R", "G", "B", "A"];
    let scan = |compression| Encoding {
        compression,
        blocks: Blocks::ScanLines,
        line_order: LineOrder::Increasing,
    };
    let compressions = [
        ("none", Compression::Uncompressed),
        ("rle", Compression::RLE),
        ("zip1", Compression::ZIP1),
        ("zip16", Compression::ZIP16),
        ("piz", Compression::PIZ),
        ("pxr24", Compression::PXR24),
        ("b44", Compression::B44),
        ("b44a", Compression::B44A),
        ("dwaa", Compression::DWAA(None)),
        ("dwab", Compression::DWAB(None)),
    ];
    for (tag, c) in compressions {
        write_exr(
            &exr_dir,
            &format!("latlong_16x8_f16_{tag}.exr"),
            vec![layer(16, 8, &rgba, 1, scan(c), None)],
        );
    }
    // PIZ and DWA blocks only shrink (and are stored compressed) from a few thousand bytes.
    for (tag, c) in [
        ("piz", Compression::PIZ),
        ("dwaa", Compression::DWAA(None)),
        ("b44", Compression::B44),
    ] {
        write_exr(
            &exr_dir,
            &format!("latlong_64x32_f16_{tag}.exr"),
            vec![layer(64, 32, &rgb, 1, scan(c), None)],
        );
    }
    for (tag, c) in [
        ("none", Compression::Uncompressed),
        ("zip16", Compression::ZIP16),
        ("pxr24", Compression::PXR24),
    ] {
        write_exr(
            &exr_dir,
            &format!("latlong_8x4_f32_{tag}.exr"),
            vec![layer(8, 4, &rgb, 0, scan(c), None)],
        );
    }
    write_exr(
        &exr_dir,
        "latlong_8x4_u32_rle.exr",
        vec![layer(8, 4, &rgb, 2, scan(Compression::RLE), None)],
    );
    let tiled = Encoding {
        compression: Compression::ZIP1,
        blocks: Blocks::Tiles(Vec2(8, 8)),
        line_order: LineOrder::Decreasing,
    };
    write_exr(
        &exr_dir,
        "cross_16x12_f16_tiled_zip.exr",
        vec![layer(16, 12, &rgb, 1, tiled, None)],
    );
    let piz_tiled = Encoding {
        compression: Compression::PIZ,
        blocks: Blocks::Tiles(Vec2(4, 4)),
        line_order: LineOrder::Increasing,
    };
    write_exr(
        &exr_dir,
        "latlong_8x4_f32_tiled_piz.exr",
        vec![layer(8, 4, &rgba, 0, piz_tiled, None)],
    );
    write_exr(
        &exr_dir,
        "two_layers_8x4.exr",
        vec![
            layer(8, 4, &["Y"], 1, scan(Compression::RLE), Some("luma")),
            layer(8, 4, &rgb, 1, scan(Compression::ZIP1), Some("colour")),
        ],
    );
    write_all_attributes(&exr_dir, "all_attributes_8x4.exr");
    write_exr(
        &exr_dir,
        "luma_only_8x4.exr",
        vec![layer(
            8,
            4,
            &["Y"],
            1,
            scan(Compression::Uncompressed),
            None,
        )],
    );
}

//! `cargo run --release -- <corpus dir>` writes small valid `.hdr` and `.exr` env maps into
//! `<corpus dir>/env_hdr` and `<corpus dir>/env_exr`: lat-long (2:1) and cross (4:3) shapes,
//! every EXR compression the `exr` crate writes, f16/f32/u32 samples, scan lines and tiles,
//! line orders, an extra layer, and an image without RGB channels (which the loader refuses).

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

//! The `.relight` file: round trip and rejection of malformed files.

mod common;

use compress::file::{ALIGN, VERSION};
use compress::{CompressSettings, Model, ModelError, compress};

fn model() -> anyhow::Result<Model> {
    let src = common::structured(16, 16, 2, 20.0);
    let (mut m, _) = compress(
        &src,
        &CompressSettings {
            tile: 16,
            ..Default::default()
        },
        &|_| {},
    )?;
    m.albedo = (0..256).map(|i| [i as f32 / 256.0, 0.5, 0.25]).collect();
    m.normal = (0..256).map(|_| [0.0, 0.0, 1.0]).collect();
    m.meta_json = r#"{"effects":{"shadows":{"on":true}}}"#.into();
    Ok(m)
}

#[test]
fn round_trip_through_a_file() -> anyhow::Result<()> {
    let m = model()?;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("scene.relight");
    m.write(&path)?;
    assert_eq!(Model::read(&path)?, m);
    // Only the model remains: the temporary file was renamed away.
    assert_eq!(std::fs::read_dir(dir.path())?.count(), 1);
    assert_eq!(Model::from_bytes(&m.to_bytes())?, m);
    // Empty G-buffer sections are accepted too.
    let bare = Model {
        albedo: vec![],
        normal: vec![],
        mask: vec![],
        ..m.clone()
    };
    assert_eq!(Model::from_bytes(&bare.to_bytes())?, bare);
    Ok(())
}

fn section_table(b: &[u8]) -> Vec<(u32, u64, u64)> {
    let count = u32::from_le_bytes(b[72..76].try_into().unwrap_or_default()) as usize;
    (0..count)
        .map(|k| {
            let o = 80 + 32 * k;
            let id = u32::from_le_bytes(b[o..o + 4].try_into().unwrap_or_default());
            let off = u64::from_le_bytes(b[o + 8..o + 16].try_into().unwrap_or_default());
            let len = u64::from_le_bytes(b[o + 16..o + 24].try_into().unwrap_or_default());
            (id, off, len)
        })
        .collect()
}

#[test]
fn sections_are_aligned() -> anyhow::Result<()> {
    let b = model()?.to_bytes();
    let table = section_table(&b);
    assert_eq!(table.len(), 13);
    for (id, off, len) in table {
        assert_eq!(off % ALIGN as u64, 0, "section {id}");
        assert!(off + len <= b.len() as u64);
    }
    Ok(())
}

#[test]
fn malformed_files_are_rejected_with_the_reason() -> anyhow::Result<()> {
    let b = model()?.to_bytes();
    // Truncated anywhere.
    for cut in [0usize, 7, 40, 100, b.len() / 2, b.len() - 1] {
        let e = Model::from_bytes(&b[..cut]);
        assert!(
            matches!(e, Err(ModelError::Truncated { .. })),
            "cut at {cut}: {e:?}"
        );
    }
    // Bad magic.
    let mut x = b.clone();
    x[0] = b'X';
    assert!(matches!(Model::from_bytes(&x), Err(ModelError::BadMagic)));
    // Wrong version.
    let mut x = b.clone();
    x[8..12].copy_from_slice(&(VERSION + 1).to_le_bytes());
    assert!(
        matches!(Model::from_bytes(&x), Err(ModelError::UnsupportedVersion { found, .. }) if found == VERSION + 1)
    );
    // A flipped bit in the header.
    let mut x = b.clone();
    x[20] ^= 0x01;
    assert!(matches!(
        Model::from_bytes(&x),
        Err(ModelError::Checksum { section: "header" })
    ));
    // A flipped bit inside each section names that section.
    for (id, off, len) in section_table(&b) {
        if len == 0 {
            continue;
        }
        let mut x = b.clone();
        x[(off + len / 2) as usize] ^= 0x10;
        match Model::from_bytes(&x) {
            Err(ModelError::Checksum { section }) => eprintln!("section {id}: {section}"),
            other => panic!("section {id}: expected a checksum error, got {other:?}"),
        }
    }
    Ok(())
}

#[test]
fn inconsistent_sizes_are_rejected() -> anyhow::Result<()> {
    let m = model()?;
    let mut short_basis = m.clone();
    short_basis.basis.pop();
    assert!(matches!(
        Model::from_bytes(&short_basis.to_bytes()),
        Err(ModelError::Inconsistent(_))
    ));
    let dir = tempfile::tempdir()?;
    assert!(matches!(
        short_basis.write(&dir.path().join("x.relight")),
        Err(ModelError::Inconsistent(_))
    ));
    let mut far_block = m.clone();
    far_block.blocks[0].w_offset = m.w.len() as u64;
    far_block.blocks[0].n = far_block.blocks[0].n.max(1);
    assert!(matches!(
        Model::from_bytes(&far_block.to_bytes()),
        Err(ModelError::Inconsistent(_))
    ));
    let mut bad_albedo = m.clone();
    bad_albedo.albedo.pop();
    assert!(matches!(
        Model::from_bytes(&bad_albedo.to_bytes()),
        Err(ModelError::Inconsistent(_))
    ));
    let mut bad_pixel = m;
    bad_pixel.pixels[0] = 256;
    assert!(matches!(
        Model::from_bytes(&bad_pixel.to_bytes()),
        Err(ModelError::Inconsistent(_))
    ));
    Ok(())
}

#[test]
fn a_cube_size_whose_light_count_overflows_is_an_error() -> anyhow::Result<()> {
    // Found by `cargo fuzz run model_reader` (fuzz/README.md): R = 0x4dff_ffff made
    // `l·N = 6 R² N` overflow (a panic with overflow checks, a wrong length without).
    let m = model()?;
    for cube in [0x4dff_ffff, u32::MAX, 1 << 31] {
        let huge = Model { cube, ..m.clone() };
        match Model::from_bytes(&huge.to_bytes()) {
            Err(ModelError::Inconsistent(msg)) => assert!(msg.contains("basis has"), "{msg}"),
            other => panic!("cube {cube}: {other:?}"),
        }
        assert!(huge.validate().is_err());
    }
    Ok(())
}

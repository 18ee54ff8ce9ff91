//! Checks shared by the fuzz targets: each feeds untrusted bytes to one of relight's readers
//! and asserts that it returns `Ok` or `Err` (libFuzzer reports any panic, overflow or
//! sanitizer fault as a crash), and that what it accepts is consistent.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use compress::Model;
use render::FrameParams;
use render::env::{Environment, SkyParams, decode_env_image, sky_environment_with_res};

const FIXED: usize = 80;
const ENTRY: usize = 32;

fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

fn u64_at(b: &[u8], o: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[o..o + 8]);
    u64::from_le_bytes(a)
}

/// Recomputes the section and header CRC32s of a `.relight` image in place, where the
/// header's section count and the section ranges allow (the layout of
/// `compress::file`). Random mutations almost always break a checksum, so without this the
/// fuzzer would never get past the checksum tests to the structural checks behind them.
/// Returns false if the buffer is too short to hold the header it declares.
pub fn fix_model_checksums(b: &mut [u8]) -> bool {
    if b.len() < FIXED {
        return false;
    }
    let count = u32_at(b, 72) as usize;
    let Some(header) = count.checked_mul(ENTRY).and_then(|t| t.checked_add(FIXED)) else {
        return false;
    };
    if header > b.len() {
        return false;
    }
    for k in 0..count {
        let o = FIXED + ENTRY * k;
        let (off, size) = (u64_at(b, o + 8), u64_at(b, o + 16));
        if let Some(end) = off.checked_add(size)
            && end <= b.len() as u64
        {
            let crc = crc32fast::hash(&b[off as usize..end as usize]);
            b[o + 24..o + 28].copy_from_slice(&crc.to_le_bytes());
        }
    }
    b[76..80].fill(0);
    let crc = crc32fast::hash(&b[..header]);
    b[76..80].copy_from_slice(&crc.to_le_bytes());
    true
}

fn tiny_env() -> &'static Environment {
    static ENV: OnceLock<Environment> = OnceLock::new();
    ENV.get_or_init(|| sky_environment_with_res(&SkyParams::default(), 4))
}

/// `Model::from_bytes` must return `Ok` or `Err`; an accepted model must pass `validate`,
/// answer its cost queries, write and read back to the same bytes, and, if the renderer's
/// stricter `validate_model` accepts it too, render on the f64 CPU path.
pub fn check_model_bytes(data: &[u8]) {
    let Ok(m) = Model::from_bytes(data) else {
        return;
    };
    m.validate()
        .expect("from_bytes returned a model that validate rejects");
    let n_global = m.n_global as usize;
    let total: u64 = m.blocks.iter().map(|b| b.cost(n_global)).sum();
    assert_eq!(total, m.cost_total());
    let _ = (m.lights(), m.active_pixels(), m.cost_per_pixel());
    let bytes = m.to_bytes();
    let back = Model::from_bytes(&bytes).expect("a model it wrote does not read back");
    assert!(
        back.to_bytes() == bytes,
        "write → read → write changed the bytes"
    );
    if render::validate::validate_model(&m).is_ok() {
        let params = FrameParams {
            yaw_deg: 30.0,
            accuracy: Some(0.25),
            ..FrameParams::default()
        };
        let px = render::cpu::render(&m, tiny_env(), &params)
            .expect("cpu::render rejects a model validate_model accepted");
        assert_eq!(px.len(), m.width as usize * m.height as usize);
    }
}

/// `decode_env_image` must return `Ok` or `Err` for bytes named `name` (whose extension picks
/// the decoder); an accepted image must be valid and, if small, build an env cube whose
/// energy is finite and non-negative.
pub fn check_env_bytes(data: &[u8], name: &str) {
    let path = Path::new(name);
    let Ok(img) = decode_env_image(data, path) else {
        return;
    };
    img.validate(path)
        .expect("decode_env_image returned an image validate rejects");
    assert_eq!(img.rgb.len(), img.width as usize * img.height as usize);
    if img.rgb.len() <= 1 << 16 {
        let env =
            Environment::from_image(&img, 4, path).expect("from_image rejects a validated image");
        let e = env.total_energy();
        assert!(e.iter().all(|v| v.is_finite() && *v >= 0.0), "energy {e:?}");
    }
}

fn scene_path() -> &'static PathBuf {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let dir = DIR.get_or_init(|| tempfile::tempdir().expect("temporary directory"));
        dir.path().join("scene.glb")
    })
}

/// `bake::load_scene` (which only reads a path) must return `Ok` or `Err` for the bytes,
/// written to `scene.glb` in an otherwise empty temporary directory.
pub fn check_scene_bytes(data: &[u8]) {
    let path = scene_path();
    std::fs::write(path, data).expect("writing the scene file");
    let _ = bake::load_scene(path);
}

/// A scene folder for [`check_gltf_uri_bytes`], made once: `scene/tri.bin` (one triangle),
/// `scene/zero.bin` (a link to `/dev/zero`), `scene/pipe.bin` (a FIFO), `scene/big.bin` (a
/// sparse 4 GiB file starting with the triangle), `scene/link.bin` (a link out of the folder)
/// and `outside.bin` beside the folder.
fn uri_scene_path() -> &'static PathBuf {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let dir = DIR.get_or_init(|| tempfile::tempdir().expect("temporary directory"));
        let scene = dir.path().join("scene");
        std::fs::create_dir(&scene).expect("scene folder");
        let tri: Vec<u8> = [0f32, 0., 0., 1., 0., 0., 0., 1., 0.]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        std::fs::write(scene.join("tri.bin"), &tri).expect("tri.bin");
        std::fs::write(dir.path().join("outside.bin"), &tri).expect("outside.bin");
        std::fs::write(scene.join("big.bin"), &tri).expect("big.bin");
        std::fs::File::options()
            .write(true)
            .open(scene.join("big.bin"))
            .and_then(|f| f.set_len(4 << 30))
            .expect("a sparse big.bin");
        std::os::unix::fs::symlink("/dev/zero", scene.join("zero.bin")).expect("zero.bin");
        std::os::unix::fs::symlink(dir.path().join("outside.bin"), scene.join("link.bin"))
            .expect("link.bin");
        let fifo = std::process::Command::new("mkfifo")
            .arg(scene.join("pipe.bin"))
            .status()
            .expect("mkfifo runs");
        assert!(fifo.success(), "mkfifo pipe.bin");
        scene.join("s.gltf")
    })
}

/// `bake::load_scene` of the bytes as `s.gltf` in the folder of [`uri_scene_path`], whose
/// buffer and image URIs may name a FIFO, a device, a sparse 4 GiB file or a path out of the
/// folder: it must return `Ok` or `Err` without blocking (libFuzzer's `-timeout`) or reading
/// without bound (`-rss_limit_mb`).
pub fn check_gltf_uri_bytes(data: &[u8]) {
    let path = uri_scene_path();
    std::fs::write(path, data).expect("writing the scene file");
    let _ = bake::load_scene(path);
}

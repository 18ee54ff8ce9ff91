//! Every WGSL shader parses and validates with naga (no GPU needed), and declares the entry
//! points the pipelines ask for.

use naga::valid::{Capabilities, ValidationFlags, Validator};

#[test]
fn all_shaders_validate() {
    for (name, src, entries) in render::shaders::ALL {
        let module = naga::front::wgsl::parse_str(src)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(src)));
        Validator::new(ValidationFlags::all(), Capabilities::empty())
            .validate(&module)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(src)));
        for entry in entries {
            assert!(
                module.entry_points.iter().any(|e| e.name == *entry),
                "{name} has no entry point {entry}"
            );
        }
    }
}

#[test]
fn float_atomic_light_shader_validates_with_its_capability_only() {
    let src = render::shaders::LIGHT_F32_ATOMIC;
    let module =
        naga::front::wgsl::parse_str(src).unwrap_or_else(|e| panic!("{}", e.emit_to_string(src)));
    Validator::new(ValidationFlags::all(), Capabilities::SHADER_FLOAT32_ATOMIC)
        .validate(&module)
        .unwrap_or_else(|e| panic!("light (f32 atomics): {}", e.emit_to_string(src)));
    // Without the capability it must be refused (the device without the feature gets LIGHT).
    assert!(
        Validator::new(ValidationFlags::all(), Capabilities::empty())
            .validate(&module)
            .is_err()
    );
    for entry in ["splat", "normalize", "project", "project_serial"] {
        assert!(
            module.entry_points.iter().any(|e| e.name == entry),
            "{entry}"
        );
    }
}

#[test]
fn broken_shader_is_rejected() {
    // The check above can fail: a type error must not validate.
    let src = "@compute @workgroup_size(1) fn main() { let x: u32 = 1.5; }";
    let parsed = naga::front::wgsl::parse_str(src);
    let ok = parsed.is_ok_and(|m| {
        Validator::new(ValidationFlags::all(), Capabilities::empty())
            .validate(&m)
            .is_ok()
    });
    assert!(!ok);
}

// Output pass (prepended with cube.wgsl and display.wgsl): the display values of the whole
// linear image, for a frame whose only change is the exposure or the tone map (pass 3 writes
// them itself otherwise).

@group(0) @binding(1) var<storage, read> linear: array<vec4<f32>>;

@compute @workgroup_size(8, 8)
fn tonemap(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= frame.width || gid.y >= frame.height {
        return;
    }
    let c = linear[gid.y * frame.width + gid.x].xyz;
    display[gid.y * frame.display_pitch + gid.x] = display_value(c);
}

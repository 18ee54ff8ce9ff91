// Pass 1's accumulation buffer where the adapter has float atomics (wgpu's
// SHADER_FLOAT32_ATOMIC, prepended to light.wgsl): one atomicAdd per value, the same sum as
// light_atomic_cas.wgsl's compare-exchange loop without its retries.

@group(0) @binding(3) var<storage, read_write> l_energy: array<atomic<f32>>;

fn energy_add(i: u32, v: f32) {
    atomicAdd(&l_energy[i], v);
}

fn energy_load(i: u32) -> f32 {
    return atomicLoad(&l_energy[i]);
}

// Whether `splat` spreads the runs of neighbouring lanes far apart (light.wgsl).
const SPLAT_SPREAD: bool = false;

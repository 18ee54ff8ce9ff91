// Pass 1's accumulation buffer where the adapter has no float atomics (prepended to
// light.wgsl): f32 bits in u32 atomics, added by a compare-exchange loop.

@group(0) @binding(3) var<storage, read_write> l_energy: array<atomic<u32>>;

fn energy_add(i: u32, v: f32) {
    var old = atomicLoad(&l_energy[i]);
    loop {
        let r = atomicCompareExchangeWeak(&l_energy[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if r.exchanged {
            break;
        }
        old = r.old_value;
    }
}

fn energy_load(i: u32) -> f32 {
    return bitcast<f32>(atomicLoad(&l_energy[i]));
}

// Whether `splat` spreads the runs of neighbouring lanes far apart (light.wgsl).
const SPLAT_SPREAD: bool = true;

//! `compress::Model::from_bytes` on arbitrary bytes, as they are and with their checksums
//! recomputed (so that mutations reach the structural checks).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    relight_fuzz::check_model_bytes(data);
    let mut fixed = data.to_vec();
    if relight_fuzz::fix_model_checksums(&mut fixed) && fixed != data {
        relight_fuzz::check_model_bytes(&fixed);
    }
});

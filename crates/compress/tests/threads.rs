//! A model is a function of the transport and the settings alone: the same bytes whatever the
//! number of threads the compression runs on (so a bake resumed on another machine, or with
//! another `RAYON_NUM_THREADS`, finishes the model the interrupted run would have written).

mod common;

use compress::{CompressSettings, Method, compress};

fn bytes_on(threads: usize, src: &compress::DenseSource, s: &CompressSettings) -> Vec<u8> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool")
        .install(|| compress(src, s, &|_| {}).expect("compress").0.to_bytes())
}

#[test]
fn models_do_not_depend_on_the_thread_count() {
    // 9216 pixels: the global basis is fitted to a 4096-row sample (randomized subspace
    // iteration, QR re-orthonormalisation); 32² tiles give tall blocks (thin SVDs).
    let src = common::mixed(96, 96, 8, 30.0);
    for method in [
        Method::Adaptive,
        Method::Global,
        Method::Blocks(16),
        Method::Cpca(6),
    ] {
        let s = CompressSettings {
            method,
            tile: 32,
            ..Default::default()
        };
        let one = bytes_on(1, &src, &s);
        for threads in [2, 3] {
            let other = bytes_on(threads, &src, &s);
            let at = one.iter().zip(&other).position(|(a, b)| a != b);
            assert!(
                one == other,
                "{method:?}: 1 thread and {threads} threads give different models ({} vs {} \
                 bytes, first difference at byte {at:?})",
                one.len(),
                other.len()
            );
        }
    }
}

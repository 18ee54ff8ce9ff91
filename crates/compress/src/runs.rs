//! Runs of consecutive light indices: the lights a batch of rows or the basis reaches are whole
//! stretches of cube texels (faces, half faces below a horizon), so gathers, scatters and
//! products go run by run instead of entry by entry.

/// A run of consecutive indices in an ascending index list: `idx[at..at + len]` is
/// `from..from + len`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct IndexRun {
    pub from: usize,
    pub at: usize,
    pub len: usize,
}

/// The maximal runs of consecutive values in the ascending `idx`.
pub(crate) fn index_runs(idx: &[usize]) -> Vec<IndexRun> {
    let mut runs: Vec<IndexRun> = Vec::new();
    for (at, &j) in idx.iter().enumerate() {
        match runs.last_mut() {
            Some(r) if r.from + r.len == j => r.len += 1,
            _ => runs.push(IndexRun {
                from: j,
                at,
                len: 1,
            }),
        }
    }
    runs
}

/// `out[k] = row[idx[k]]` for the index list whose runs are `runs` (`out` as long as it).
pub(crate) fn gather_runs(row: &[f32], runs: &[IndexRun], out: &mut [f32]) {
    for r in runs {
        out[r.at..r.at + r.len].copy_from_slice(&row[r.from..r.from + r.len]);
    }
}

/// `row[idx[k]] = vals[k]` for the index list whose runs are `runs`, every other entry of
/// `row` zero.
pub(crate) fn scatter_runs(vals: &[f32], runs: &[IndexRun], row: &mut [f32]) {
    let mut end = 0;
    for r in runs {
        row[end..r.from].fill(0.0);
        row[r.from..r.from + r.len].copy_from_slice(&vals[r.at..r.at + r.len]);
        end = r.from + r.len;
    }
    row[end..].fill(0.0);
}

/// Zero columns shorter than this between lit ones are multiplied rather than skipped: it
/// trades a few multiply-adds by zero against the fixed overhead of one more product per run
/// (`stages` bench, `basis_gram` and `projection`).
const RUN_GAP: usize = 16;

/// The runs `[a, b)` of positions in `support` where some of the `count` rows (`l` entries
/// each) is non-zero, with gaps shorter than [`RUN_GAP`] closed.
pub(crate) fn lit_runs(
    rows: &[f32],
    l: usize,
    count: usize,
    support: &[usize],
) -> Vec<(usize, usize)> {
    let mut any = vec![false; support.len()];
    for row in rows.chunks_exact(l).take(count) {
        for (a, &j) in any.iter_mut().zip(support) {
            *a |= row[j] != 0.0;
        }
    }
    runs_of(&any)
}

/// The runs `[a, b)` of `true` in `any`, with gaps shorter than [`RUN_GAP`] closed.
pub(crate) fn runs_of(any: &[bool]) -> Vec<(usize, usize)> {
    let mut runs: Vec<(usize, usize)> = Vec::new();
    for (k, _) in any.iter().enumerate().filter(|(_, a)| **a) {
        match runs.last_mut() {
            Some(r) if k - r.1 < RUN_GAP => r.1 = k + 1,
            _ => runs.push((k, k + 1)),
        }
    }
    runs
}

//! The blocks and ranks of a group of tiles: the least cost `Σ n_i (N + p_i)` (paper eq. 19)
//! whose image error meets every probe's budget, found as a Lagrangian relaxation with one
//! multiplier per probe.
//!
//! For multipliers `λ_k` every tile's quadtree is pruned bottom-up (a block is split when its
//! children's `cost + Σ_k λ_k err_k` is lower: the d-metric's comparison of eq. 23 with the
//! image error in place of the Frobenius norm), each leaf at the rank that minimises the same
//! sum. A common scale of the `λ_k` is searched until every budget holds; then the probes
//! with slack get smaller multipliers, so that the easy probes stop paying for the hard ones.

use super::node::Tile;

/// One chosen block: a node of a tile at a rank.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Leaf {
    /// Tile index in the group.
    pub tile: usize,
    /// Node index in the tile.
    pub node: usize,
    /// Rank `n`.
    pub rank: usize,
}

/// A pruning of every tile of a group.
#[derive(Clone, Debug, Default)]
pub(super) struct Choice {
    /// The blocks.
    pub leaves: Vec<Leaf>,
    /// `Σ n (N + p)` over the blocks.
    pub cost: f64,
    /// Per probe, the summed squared relative error.
    pub err: Vec<f64>,
}

impl Choice {
    /// Largest `err_k / budget_k`.
    fn worst(&self, budget: &[f64]) -> f64 {
        self.err
            .iter()
            .zip(budget)
            .map(|(e, b)| e / b)
            .fold(0.0, f64::max)
    }
}

/// Scale steps of the search before it gives up and keeps every block at full rank.
const MAX_DOUBLINGS: usize = 400;
/// Bisection steps on the common scale, in log space.
const BISECTIONS: usize = 14;
/// Rounds of lowering the multipliers of probes with slack.
const REWEIGHTS: usize = 10;

/// The least-cost pruning of `tiles` with `err_k ≤ budget_k` for every probe, at a cost of
/// `n (n_lights + p)` per block.
pub(super) fn choose(tiles: &[Tile], budget: &[f64], n_lights: f64) -> Choice {
    let k = budget.len();
    let feasible = |c: &Choice| c.worst(budget) <= 1.0;
    let mut scale = 1.0;
    let mut best = solve(tiles, &vec![scale; k], n_lights);
    // The common scale: the smallest power of two that meets every budget, then bisection.
    let (mut lo, mut hi);
    if feasible(&best) {
        hi = scale;
        lo = scale;
        for _ in 0..MAX_DOUBLINGS {
            lo /= 2.0;
            let c = solve(tiles, &vec![lo; k], n_lights);
            if !feasible(&c) {
                break;
            }
            hi = lo;
            best = c;
        }
    } else {
        lo = scale;
        hi = scale;
        let mut found = false;
        for _ in 0..MAX_DOUBLINGS {
            hi *= 2.0;
            let c = solve(tiles, &vec![hi; k], n_lights);
            if feasible(&c) {
                best = c;
                found = true;
                break;
            }
            lo = hi;
        }
        if !found {
            return full_rank(tiles, n_lights, k);
        }
    }
    for _ in 0..BISECTIONS {
        scale = (lo * hi).sqrt();
        let c = solve(tiles, &vec![scale; k], n_lights);
        if feasible(&c) {
            hi = scale;
            best = c;
        } else {
            lo = scale;
        }
    }
    // Per-probe multipliers: lower those with slack, raise any budget that then breaks.
    let mut lambda = vec![hi; k];
    let mut current = best.clone();
    for _ in 0..REWEIGHTS {
        for q in 0..k {
            let ratio = (current.err[q] / budget[q]).clamp(1e-3, 1.0);
            lambda[q] *= ratio.sqrt();
        }
        current = solve(tiles, &lambda, n_lights);
        for _ in 0..MAX_DOUBLINGS {
            if feasible(&current) {
                break;
            }
            for q in 0..k {
                if current.err[q] > budget[q] {
                    lambda[q] *= 1.5;
                }
            }
            current = solve(tiles, &lambda, n_lights);
        }
        if !feasible(&current) {
            break;
        }
        if current.cost < best.cost {
            best = current.clone();
        }
    }
    best
}

/// The pruning that minimises `cost + Σ_k λ_k err_k` tile by tile.
fn solve(tiles: &[Tile], lambda: &[f64], n_lights: f64) -> Choice {
    let mut choice = Choice {
        err: vec![0.0; lambda.len()],
        ..Choice::default()
    };
    for (t, tile) in tiles.iter().enumerate() {
        if tile.nodes.is_empty() {
            continue;
        }
        let mut leaves = Vec::new();
        prune(tile, 0, lambda, n_lights, &mut leaves);
        for &(node, rank) in &leaves {
            add(&mut choice, tile, t, node, rank, n_lights);
        }
    }
    choice
}

fn add(choice: &mut Choice, tile: &Tile, t: usize, node: usize, rank: usize, n_lights: f64) {
    let nd = &tile.nodes[node];
    let k = choice.err.len();
    choice.leaves.push(Leaf {
        tile: t,
        node,
        rank,
    });
    choice.cost += rank as f64 * (n_lights + nd.p() as f64);
    for (e, v) in choice.err.iter_mut().zip(&nd.err[rank * k..(rank + 1) * k]) {
        *e += v;
    }
}

/// Prunes the subtree of `node`, pushing its chosen `(node, rank)` leaves; returns its value.
fn prune(
    tile: &Tile,
    node: usize,
    lambda: &[f64],
    n_lights: f64,
    out: &mut Vec<(usize, usize)>,
) -> f64 {
    let nd = &tile.nodes[node];
    let (p, k) = (nd.p(), lambda.len());
    let (mut rank, mut value) = (0, f64::INFINITY);
    for n in 0..=p {
        let e: f64 = nd.err[n * k..(n + 1) * k]
            .iter()
            .zip(lambda)
            .map(|(e, l)| e * l)
            .sum();
        let v = n as f64 * (n_lights + p as f64) + e;
        if v < value {
            (rank, value) = (n, v);
        }
    }
    if !nd.children.is_empty() {
        let mark = out.len();
        let split: f64 = nd
            .children
            .iter()
            .map(|&c| prune(tile, c, lambda, n_lights, out))
            .sum();
        if split < value {
            return split;
        }
        out.truncate(mark);
    }
    out.push((node, rank));
    value
}

/// Every tile's root at full rank: exact, the fallback when no scale meets the budgets.
fn full_rank(tiles: &[Tile], n_lights: f64, k: usize) -> Choice {
    let mut choice = Choice {
        err: vec![0.0; k],
        ..Choice::default()
    };
    for (t, tile) in tiles.iter().enumerate() {
        if let Some(root) = tile.nodes.first() {
            add(&mut choice, tile, t, 0, root.p(), n_lights);
        }
    }
    choice
}

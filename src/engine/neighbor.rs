//! Neighbour search: a cell grid builds a Verlet pair list (each pair once, with a skin),
//! rebuilt when some sphere has moved more than half the skin.
//!
//! Contact history lives in a flat array parallel to the pair list; a rebuild carries it
//! over to the new list by the spheres' slots in the old one (a short search per new pair at
//! rebuild time, nothing in the step).

use super::state::{dot, sub, Particles};
use serde::{Deserialize, Serialize};

/// One candidate pair of sphere slots, `i` and `j` (i's force is the pair force, j gets minus).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Pair {
    /// First slot.
    pub i: u32,
    /// Second slot.
    pub j: u32,
}

/// The Verlet list with its contact history.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct NeighborList {
    /// Candidate pairs (centres closer than R_i + R_j + skin at the last rebuild).
    pub pairs: Vec<Pair>,
    /// Stored tangential spring force of each pair, the force on `i` (N); zero when not touching.
    pub shear: Vec<[f64; 3]>,
    /// Centres at the last rebuild (m).
    pub reference: Vec<[f64; 3]>,
    /// Skin distance (m).
    pub skin: f64,
    /// Number of rebuilds so far.
    pub rebuilds: u64,
}

/// Reusable buffers of the cell grid (not part of the state).
#[derive(Debug, Default, Clone)]
pub struct Grid {
    cell_of: Vec<u32>,
    cell_start: Vec<u32>,
    cell_items: Vec<u32>,
    /// The old list's touching pairs by first slot: row i is `history[history_start[i]..]`.
    history_start: Vec<u32>,
    history: Vec<(u32, [f64; 3])>,
    /// The pairs found by each part of the search.
    found: Vec<Vec<Pair>>,
}

/// A grid of cubic cells of side `cell` (m) from the corner `lo`, `dims` cells per axis.
#[derive(Clone, Copy)]
struct Cells {
    lo: [f64; 3],
    dims: [usize; 3],
    cell: f64,
    skin: f64,
}

impl Cells {
    /// The cell holding `p` (spheres beyond the grid in the nearest cell).
    fn index(&self, p: [f64; 3]) -> [i64; 3] {
        [0, 1, 2]
            .map(|a| (((p[a] - self.lo[a]) / self.cell) as i64).clamp(0, self.dims[a] as i64 - 1))
    }

    /// The flat index of cell `c`.
    fn flat(&self, c: [i64; 3]) -> usize {
        (c[0] as usize * self.dims[1] + c[1] as usize) * self.dims[2] + c[2] as usize
    }

    /// Appends to `out` the pairs (i, j > i) of sphere `i` within reach (radii plus skin):
    /// every sphere against spheres of higher slot in the 27 surrounding cells; when the
    /// slots are in cell order (as after [`spatial_order`] with this cell size) those lie
    /// only in the sphere's own cell and the 13 cells after it in cell order. The cells of
    /// one (dx, dy) column next to each other in z are one run of `cell_items`.
    fn pairs_of(
        &self,
        i: usize,
        particles: &Particles,
        cell_start: &[u32],
        cell_items: &[u32],
        in_cell_order: bool,
        out: &mut Vec<Pair>,
    ) {
        let dims = self.dims;
        let pi = particles.position[i];
        let ri = particles.radius[i];
        let ci = self.index(pi);
        for dx in -1..=1i64 {
            for dy in -1..=1i64 {
                // in cell order: the own column from the own cell on, and later columns
                let dz_from = match (in_cell_order, (dx, dy).cmp(&(0, 0))) {
                    (true, std::cmp::Ordering::Less) => continue,
                    (true, std::cmp::Ordering::Equal) => 0,
                    _ => -1,
                };
                let (cx, cy) = (ci[0] + dx, ci[1] + dy);
                if cx < 0 || cx >= dims[0] as i64 || cy < 0 || cy >= dims[1] as i64 {
                    continue;
                }
                let z_lo = (ci[2] + dz_from).max(0);
                let z_hi = (ci[2] + 1).min(dims[2] as i64 - 1);
                let first = cell_start[self.flat([cx, cy, z_lo])] as usize;
                let end = cell_start[self.flat([cx, cy, z_hi]) + 1] as usize;
                let run = &cell_items[first..end];
                // every sphere of the run written, only those in reach kept (no branch)
                let base = out.len();
                out.resize(base + run.len(), Pair { i: 0, j: 0 });
                let mut kept = base;
                for &j in run {
                    let reach = ri + particles.radius[j as usize] + self.skin;
                    let d = sub(particles.position[j as usize], pi);
                    out[kept] = Pair { i: i as u32, j };
                    kept += ((j as usize > i) & (dot(d, d) < reach * reach)) as usize;
                }
                out.truncate(kept);
            }
        }
    }
}

impl NeighborList {
    /// An empty list with the given skin (m).
    pub fn new(skin: f64) -> Self {
        NeighborList {
            skin,
            ..Default::default()
        }
    }

    /// Rebuilds the pair list for the current positions, carrying contact history over:
    /// `old_slot[s]` is the slot in the current list of the sphere now in slot `s` (u32::MAX
    /// for a sphere not in it).
    pub fn rebuild(&mut self, particles: &Particles, old_slot: &[u32], grid: &mut Grid) {
        self.rebuild_in_parts(particles, old_slot, grid, 1);
    }

    /// [`NeighborList::rebuild`] with the pair search and the history carry-over split into
    /// `parts` pieces, run on the members of the current team when it has `parts` (see
    /// `broadcast_parts`). The list is the same for every `parts`.
    pub fn rebuild_in_parts(
        &mut self,
        particles: &Particles,
        old_slot: &[u32],
        grid: &mut Grid,
        parts: usize,
    ) {
        self.index_history(grid);
        let n = particles.len();
        let parts = parts.max(1);
        let max_radius = particles.radius.iter().copied().fold(0.0, f64::max);
        let cell = (2.0 * max_radius + self.skin).max(1e-9);
        let (lo, dims) = bounds(&particles.position, cell);
        let cells = Cells {
            lo,
            dims,
            cell,
            skin: self.skin,
        };
        grid.cell_of.clear();
        grid.cell_of.extend(
            particles
                .position
                .iter()
                .map(|&p| cells.flat(cells.index(p)) as u32),
        );
        sort_by_cell(
            &grid.cell_of,
            dims[0] * dims[1] * dims[2],
            &mut grid.cell_start,
            &mut grid.cell_items,
        );
        let in_cell_order = grid.cell_of.windows(2).all(|w| w[0] <= w[1]);
        // the search, in ranges of first slots: each range's pairs sorted by (i, j) on their
        // own, the ranges in order, make the whole list sorted
        let Grid {
            cell_start,
            cell_items,
            found,
            history_start,
            history,
            ..
        } = grid;
        found.resize_with(parts, Vec::new);
        // the old list is no longer needed (its springs are indexed): part 0 fills its
        // buffer, which then becomes the list without a copy
        std::mem::swap(&mut found[0], &mut self.pairs);
        let search: Vec<_> = found
            .iter_mut()
            .enumerate()
            .map(|(t, out)| (t * n / parts..(t + 1) * n / parts, out))
            .collect();
        super::broadcast_parts(search, |(range, out)| {
            // the list's header on this thread's stack: the parts' headers share a cache line
            let mut list = std::mem::take(out);
            list.clear();
            for i in range {
                cells.pairs_of(
                    i,
                    particles,
                    cell_start,
                    cell_items,
                    in_cell_order,
                    &mut list,
                );
            }
            // the cells are visited in a fixed order, but sort by (i, j) so the pair order
            // depends only on slots
            list.sort_unstable_by_key(|p| ((p.i as u64) << 32) | p.j as u64);
            *out = list;
        });
        std::mem::swap(&mut found[0], &mut self.pairs);
        for f in &found[1..] {
            self.pairs.extend_from_slice(f);
        }
        // carry history over: the pair's spheres in the old list, the spring as the force on
        // the new first sphere
        let history_row = |i: u32| {
            let old = old_slot.get(i as usize).copied().unwrap_or(u32::MAX) as usize;
            (old, history_start.get(old..old + 2))
        };
        let carried = |p: &Pair| {
            let ((oi, row_i), (oj, row_j)) = (history_row(p.i), history_row(p.j));
            let (row, other, flip) = if oi < oj {
                (row_i, oj, false)
            } else {
                (row_j, oi, true)
            };
            let Some(&[start, end]) = row else {
                return [0.0; 3];
            };
            let found = history[start as usize..end as usize]
                .iter()
                .find(|h| h.0 as usize == other);
            match found {
                Some(&(_, s)) if flip => [-s[0], -s[1], -s[2]],
                Some(&(_, s)) => s,
                None => [0.0; 3],
            }
        };
        self.shear.clear();
        self.shear.resize(self.pairs.len(), [0.0; 3]);
        // `parts` pieces (the last ones short or empty), one per member
        let per_part = self.pairs.len().div_ceil(parts);
        let lengths = || std::iter::repeat_n(per_part, parts);
        let carry: Vec<_> = super::split_by_lengths(&mut self.pairs, lengths())
            .zip(super::split_by_lengths(&mut self.shear, lengths()))
            .collect();
        super::broadcast_parts(carry, |(pairs, shear)| {
            for (p, s) in pairs.iter().zip(shear) {
                *s = carried(p);
            }
        });
        self.reference.clear();
        self.reference.extend_from_slice(&particles.position);
        self.rebuilds += 1;
    }

    /// Indexes the touching pairs of the current list (a spring not all zeros) by first slot
    /// into `grid` (the pairs are sorted by i, so the entries of a row come together).
    fn index_history(&self, grid: &mut Grid) {
        let held = |s: &[f64; 3]| s[0] != 0.0 || s[1] != 0.0 || s[2] != 0.0;
        let rows = self.pairs.last().map_or(0, |p| p.i as usize + 1);
        grid.history_start.clear();
        grid.history_start.resize(rows + 1, 0);
        grid.history.clear();
        for (p, s) in self.pairs.iter().zip(&self.shear) {
            if held(s) {
                grid.history_start[p.i as usize + 1] += 1;
                grid.history.push((p.j, *s));
            }
        }
        for i in 0..rows {
            grid.history_start[i + 1] += grid.history_start[i];
        }
    }
}

/// Lower corner and cell counts of a grid of cubes of side `cell` covering all `positions`.
fn bounds(positions: &[[f64; 3]], cell: f64) -> ([f64; 3], [usize; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in positions {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    if positions.is_empty() {
        return ([0.0; 3], [1, 1, 1]);
    }
    // cap the cell count (at 64 per axis beyond the first 2^18 cells in all) so that stray
    // spheres cannot make the grid huge; spheres beyond the last cell share it (still exact)
    let mut dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / cell) as usize + 1).max(1));
    while dims.iter().product::<usize>() > (1 << 18).max(8 * positions.len()) {
        let widest = (0..3).max_by_key(|&a| dims[a]).unwrap_or(0);
        dims[widest] = (dims[widest] / 2).max(1);
    }
    (lo, dims)
}

/// Checks what the pair pass relies on (its unchecked loads and sums): `pairs` sorted by first
/// sphere, each pair's first sphere below its second and the second below `n`. A list made
/// by [`NeighborList::rebuild`] always is; one read from a file may not be.
pub fn check_pairs(pairs: &[Pair], n: usize) -> std::result::Result<(), String> {
    let mut last = 0;
    for (k, p) in pairs.iter().enumerate() {
        if p.i < last || p.i >= p.j || p.j as usize >= n {
            return Err(format!(
                "pair {k} ({}, {}) breaks the order of the pair list (first spheres \
                 non-decreasing, first below second, second below {n})",
                p.i, p.j
            ));
        }
        last = p.i;
    }
    Ok(())
}

/// A permutation of slots in cell order (x-major), for memory locality.
pub fn spatial_order(particles: &Particles, cell: f64) -> Vec<u32> {
    let (lo, dims) = bounds(&particles.position, cell);
    let cells = Cells {
        lo,
        dims,
        cell,
        skin: 0.0,
    };
    let keys: Vec<u32> = particles
        .position
        .iter()
        .map(|&p| cells.flat(cells.index(p)) as u32)
        .collect();
    let n_cells = dims[0] * dims[1] * dims[2];
    let mut order = Vec::new();
    if n_cells > 8 * keys.len() {
        // a dilute scene: cheaper to sort the slots than to count over the cells
        order.extend(0..keys.len() as u32);
        order.sort_unstable_by_key(|&k| (keys[k as usize], k));
    } else {
        sort_by_cell(&keys, n_cells, &mut Vec::new(), &mut order);
    }
    order
}

/// Counting sort of the slots by their cells `cell_of` (below `cells`): `items` lists the
/// slots of cell c at `start[c]..start[c + 1]`, ascending within a cell (the order of sorting
/// by (cell, slot)).
fn sort_by_cell(cell_of: &[u32], cells: usize, start: &mut Vec<u32>, items: &mut Vec<u32>) {
    start.clear();
    start.resize(cells + 1, 0);
    for &c in cell_of {
        start[c as usize + 1] += 1;
    }
    for c in 0..cells {
        start[c + 1] += start[c];
    }
    items.clear();
    items.resize(cell_of.len(), 0);
    let mut fill = start.clone();
    for (k, &c) in cell_of.iter().enumerate() {
        items[fill[c as usize] as usize] = k as u32;
        fill[c as usize] += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The old slot of each sphere of `now`, found by id in `old_ids`.
    fn by_id(old_ids: &[u32], now: &Particles) -> Vec<u32> {
        now.id
            .iter()
            .map(|id| {
                old_ids
                    .iter()
                    .position(|o| o == id)
                    .map_or(u32::MAX, |k| k as u32)
            })
            .collect()
    }

    /// 400 spheres at random in a cube of side `side` (m), with the id and radius (m) of
    /// each index, and the generator for more.
    fn random_box(
        side: f64,
        seed: u64,
        id: impl Fn(u32) -> u32,
        radius: impl Fn(u32) -> f64,
    ) -> (Particles, crate::rng::SplitMix64) {
        let mut rng = crate::rng::SplitMix64::new(seed);
        let mut p = Particles::default();
        for k in 0..400u32 {
            let x = [0, 1, 2].map(|_| side * rng.uniform());
            p.push(id(k), x, radius(k), 2540.0);
        }
        (p, rng)
    }

    fn three() -> Particles {
        let mut p = Particles::default();
        for (id, x) in [(10u32, 0.0), (20, 0.0159), (30, 0.05)] {
            p.push(id, [x, 0.0, 0.0], 0.008, 2540.0);
        }
        p
    }

    #[test]
    fn each_pair_once_within_the_skin() {
        let p = three();
        let mut nl = NeighborList::new(0.002);
        nl.rebuild(&p, &[], &mut Grid::default());
        assert_eq!(nl.pairs, vec![Pair { i: 0, j: 1 }]);
    }

    #[test]
    fn history_survives_a_rebuild_with_reordered_slots_and_flips_with_the_pair() {
        let p = three();
        let ids = p.id.clone();
        let mut nl = NeighborList::new(0.002);
        let mut grid = Grid::default();
        nl.rebuild(&p, &[], &mut grid);
        nl.shear[0] = [0.0, 1.5, -2.0]; // force on id 10 from id 20
                                        // reorder the slots: id 20 now comes first, so the pair is (20, 10)
        let mut q = p.clone();
        q.permute(&[1, 0, 2]);
        nl.rebuild(&q, &by_id(&ids, &q), &mut grid);
        assert_eq!(nl.pairs, vec![Pair { i: 0, j: 1 }]);
        assert_eq!(q.id[0], 20);
        // stored as the force on slot i (id 20): minus the force on id 10
        assert_eq!(nl.shear[0], [0.0, -1.5, 2.0]);
        // once the contact is gone its history is dropped by the force pass (zeroed) and
        // a zero history is not carried
        nl.shear[0] = [0.0; 3];
        nl.rebuild(&q, &by_id(&q.id, &q), &mut grid);
        assert_eq!(nl.shear[0], [0.0; 3]);
    }

    #[test]
    fn a_rebuilt_list_is_in_the_order_the_pair_pass_needs_and_others_are_refused() {
        let (p, _) = random_box(0.1, 7, |k| k, |_| 0.008);
        let mut nl = NeighborList::new(0.0016);
        nl.rebuild(&p, &[], &mut Grid::default());
        assert!(nl.pairs.len() > 100, "{} pairs", nl.pairs.len());
        let n = p.len();
        assert_eq!(check_pairs(&nl.pairs, n), Ok(()));
        let k = nl.pairs.len() / 2;
        let mut reversed = nl.pairs.clone();
        reversed[k] = Pair {
            i: reversed[k].j,
            j: reversed[k].i,
        };
        assert!(
            check_pairs(&reversed, n).is_err(),
            "a pair with i > j passed"
        );
        let mut unsorted = nl.pairs.clone();
        unsorted.swap(0, nl.pairs.len() - 1);
        assert!(
            check_pairs(&unsorted, n).is_err(),
            "an unsorted list passed"
        );
        let beyond = [Pair { i: 0, j: n as u32 }];
        assert!(
            check_pairs(&beyond, n).is_err(),
            "a slot beyond the spheres passed"
        );
    }

    #[test]
    fn every_spring_follows_its_pair_through_a_shuffle_of_the_slots() {
        // 400 spheres in a 0.15 m box, a distinct spring on two pairs in three (the third
        // touching pair not), then the slots shuffled: each pair of ids keeps its spring,
        // oriented as the force on its new first sphere, and the springless ones stay zero
        let (mut p, mut rng) = random_box(0.15, 5, |k| 1000 + 7 * k, |_| 0.008);
        let mut grid = Grid::default();
        let mut nl = NeighborList::new(0.0016);
        nl.rebuild(&p, &[], &mut grid);
        assert!(nl.pairs.len() > 200, "only {} pairs", nl.pairs.len());
        let mut want = std::collections::HashMap::new();
        for (k, pair) in nl.pairs.iter().enumerate() {
            let s = if k % 3 == 2 {
                [0.0; 3]
            } else {
                [k as f64, -0.5 * k as f64, 1.0]
            };
            nl.shear[k] = s;
            want.insert((p.id[pair.i as usize], p.id[pair.j as usize]), s);
        }
        let mut order: Vec<u32> = (0..p.len() as u32).collect();
        for k in (1..order.len()).rev() {
            order.swap(k, (rng.uniform() * (k + 1) as f64) as usize);
        }
        let old_ids = p.id.clone();
        p.permute(&order);
        nl.rebuild(&p, &by_id(&old_ids, &p), &mut grid);
        assert_eq!(nl.pairs.len(), want.len());
        let mut carried = 0;
        for (pair, s) in nl.pairs.iter().zip(&nl.shear) {
            let (a, b) = (p.id[pair.i as usize], p.id[pair.j as usize]);
            let expect = match (want.get(&(a, b)), want.get(&(b, a))) {
                (Some(w), None) => *w,
                (None, Some(w)) => w.map(|x| -x),
                _ => panic!("pair ({a}, {b}) not in the old list exactly once"),
            };
            assert_eq!(*s, expect, "({a}, {b})");
            carried += (*s != [0.0; 3]) as usize;
        }
        assert!(carried > 100, "only {carried} springs carried");
    }

    #[test]
    fn spatial_order_sorts_slots_by_cell_then_slot() {
        // 400 spheres in a 0.15 m box, cells of 0.02 m (counted) and of 0.002 m (a dilute
        // grid, sorted): the order is a permutation whose cells (x-major) never decrease and
        // whose slots rise within a cell
        let (p, _) = random_box(0.15, 3, |k| k, |_| 0.008);
        for (cell, min_cells, max_cells) in [(0.02, 100, 3200), (0.002, 3201, usize::MAX)] {
            let order = spatial_order(&p, cell);
            let (lo, dims) = bounds(&p.position, cell);
            let cells = dims.iter().product::<usize>();
            assert!((min_cells..=max_cells).contains(&cells), "{dims:?}");
            let key = |k: u32| {
                let x = p.position[k as usize];
                let c = [0, 1, 2].map(|a| (((x[a] - lo[a]) / cell) as usize).min(dims[a] - 1));
                (c[0] * dims[1] + c[1]) * dims[2] + c[2]
            };
            let mut seen = order.clone();
            seen.sort_unstable();
            assert_eq!(seen, (0..400).collect::<Vec<u32>>());
            for w in order.windows(2) {
                assert!((key(w[0]), w[0]) < (key(w[1]), w[1]), "{w:?}");
            }
        }
    }

    #[test]
    fn a_rebuild_split_into_parts_gives_the_same_list_and_springs() {
        // 400 spheres with springs on two pairs in three, the slots shuffled (27-cell search)
        // or put in cell order (own and later cells): the list and the carried springs of a
        // rebuild in 2, 3 or 4 parts (threads through rayon::join) equal those in one part
        let (p, mut rng) = random_box(
            0.15,
            11,
            |k| 500 + 3 * k,
            |k| 0.007 + 0.001 * (k % 2) as f64,
        );
        let mut nl = NeighborList::new(0.0016);
        nl.rebuild(&p, &[], &mut Grid::default());
        for (k, s) in nl.shear.iter_mut().enumerate() {
            if k % 3 != 2 {
                *s = [k as f64, 1.0, -2.0];
            }
        }
        let mut shuffled: Vec<u32> = (0..p.len() as u32).collect();
        for k in (1..shuffled.len()).rev() {
            shuffled.swap(k, (rng.uniform() * (k + 1) as f64) as usize);
        }
        let cell_order = spatial_order(&p, 2.0 * 0.008 + 0.0016);
        for order in [shuffled, cell_order] {
            let mut q = p.clone();
            q.permute(&order);
            let mut one = nl.clone();
            one.rebuild(&q, &order, &mut Grid::default());
            assert!(one.pairs.len() > 200, "only {} pairs", one.pairs.len());
            assert!(one.shear.iter().filter(|s| **s != [0.0; 3]).count() > 100);
            for parts in 2..=4 {
                let mut split = nl.clone();
                split.rebuild_in_parts(&q, &order, &mut Grid::default(), parts);
                assert_eq!(split, one, "{parts} parts");
            }
        }
        // more parts than spheres, and no spheres, with one grid reused across part counts
        let mut grid = Grid::default();
        for (spheres, pairs) in [(three(), 1), (Particles::default(), 0)] {
            for parts in [5, 1, 2] {
                let mut few = NeighborList::new(0.002);
                few.rebuild_in_parts(&spheres, &[], &mut grid, parts);
                assert_eq!(few.pairs.len(), pairs, "{parts} parts");
            }
        }
    }

    #[test]
    fn the_list_is_every_pair_within_reach_whether_or_not_slots_are_in_cell_order() {
        // 400 spheres of two sizes in a 0.2 m box: the list must equal the brute-force one,
        // in random slot order (27-cell search) and in cell order (own and later cells only)
        let radius = |k| if k % 3 == 0 { 0.006 } else { 0.008 };
        let (mut p, _) = random_box(0.2, 11, |k| k, radius);
        let skin = 0.0016;
        let brute = |p: &Particles| {
            let mut pairs = Vec::new();
            for i in 0..p.len() {
                for j in i + 1..p.len() {
                    let reach = p.radius[i] + p.radius[j] + skin;
                    let d = sub(p.position[j], p.position[i]);
                    if dot(d, d) < reach * reach {
                        pairs.push(Pair {
                            i: i as u32,
                            j: j as u32,
                        });
                    }
                }
            }
            pairs
        };
        let mut grid = Grid::default();
        let mut nl = NeighborList::new(skin);
        nl.rebuild(&p, &[], &mut grid);
        assert_eq!(nl.pairs, brute(&p));
        assert!(nl.pairs.len() > 100, "only {} pairs", nl.pairs.len());
        let order = spatial_order(&p, 2.0 * 0.008 + skin);
        let ids = p.id.clone();
        p.permute(&order);
        nl.rebuild(&p, &by_id(&ids, &p), &mut grid);
        assert_eq!(nl.pairs, brute(&p));
    }
}

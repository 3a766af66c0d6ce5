//! A bounding volume hierarchy over axis-aligned boxes, built with binned SAH (deterministic:
//! same boxes, same tree) and walked front to back with an explicit stack. It knows nothing of
//! what the boxes hold: callers intersect the primitives.

use glam::Vec3;

#[derive(Debug, Clone, Copy)]
pub struct BvhNode {
    pub lo: Vec3,
    pub hi: Vec3,
    /// Leaf: first index into `Bvh::indices`; interior: index of the right child (left is next).
    pub first: u32,
    /// Leaf: primitive count (> 0); interior: 0.
    pub count: u32,
}

#[derive(Debug, Clone, Default)]
pub struct Bvh {
    pub nodes: Vec<BvhNode>,
    pub indices: Vec<u32>,
}

const BINS: usize = 12;
const LEAF_SIZE: usize = 4;
/// Below this depth the tree splits by SAH; from it on by the median, which halves the count:
/// so no tree is deeper than `SAH_DEPTH + 32` (u32 primitive counts), and the traversal's
/// stack (one entry per level plus one) can never overflow `STACK`.
const SAH_DEPTH: usize = 24;
const STACK: usize = 64;
const _: () = assert!(SAH_DEPTH + 32 + 2 <= STACK);

fn area(lo: Vec3, hi: Vec3) -> f32 {
    let e = (hi - lo).max(Vec3::ZERO);
    2.0 * (e.x * e.y + e.y * e.z + e.z * e.x)
}

impl Bvh {
    /// Build over the boxes `(lo, hi)` of the primitives `0..boxes.len()`.
    pub fn build(boxes: &[(Vec3, Vec3)]) -> Bvh {
        let mut bvh = Bvh {
            nodes: Vec::with_capacity(2 * boxes.len() / LEAF_SIZE + 1),
            indices: (0..boxes.len() as u32).collect(),
        };
        if boxes.is_empty() {
            return bvh;
        }
        let centres: Vec<Vec3> = boxes.iter().map(|(a, b)| (*a + *b) * 0.5).collect();
        bvh.split(boxes, &centres, 0, boxes.len(), 0);
        bvh
    }

    fn split(
        &mut self,
        boxes: &[(Vec3, Vec3)],
        centres: &[Vec3],
        start: usize,
        end: usize,
        depth: usize,
    ) -> usize {
        let node = self.nodes.len();
        let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        let (mut clo, mut chi) = (lo, hi);
        for &i in &self.indices[start..end] {
            lo = lo.min(boxes[i as usize].0);
            hi = hi.max(boxes[i as usize].1);
            clo = clo.min(centres[i as usize]);
            chi = chi.max(centres[i as usize]);
        }
        self.nodes.push(BvhNode {
            lo,
            hi,
            first: start as u32,
            count: (end - start) as u32,
        });
        let n = end - start;
        if n <= LEAF_SIZE {
            return node;
        }
        // Binned SAH along the widest centroid axis.
        let ext = chi - clo;
        let axis = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        if ext[axis] <= 0.0 {
            return node;
        }
        let bin_of =
            |c: Vec3| (((c[axis] - clo[axis]) / ext[axis] * BINS as f32) as usize).min(BINS - 1);
        let mut counts = [0usize; BINS];
        let mut blo = [Vec3::splat(f32::INFINITY); BINS];
        let mut bhi = [Vec3::splat(f32::NEG_INFINITY); BINS];
        for &i in &self.indices[start..end] {
            let b = bin_of(centres[i as usize]);
            counts[b] += 1;
            blo[b] = blo[b].min(boxes[i as usize].0);
            bhi[b] = bhi[b].max(boxes[i as usize].1);
        }
        let mut best = (f32::INFINITY, 0usize);
        for s in 1..BINS {
            let (mut l_lo, mut l_hi, mut l_n) = (
                Vec3::splat(f32::INFINITY),
                Vec3::splat(f32::NEG_INFINITY),
                0,
            );
            for b in 0..s {
                l_lo = l_lo.min(blo[b]);
                l_hi = l_hi.max(bhi[b]);
                l_n += counts[b];
            }
            let (mut r_lo, mut r_hi, mut r_n) = (
                Vec3::splat(f32::INFINITY),
                Vec3::splat(f32::NEG_INFINITY),
                0,
            );
            for b in s..BINS {
                r_lo = r_lo.min(blo[b]);
                r_hi = r_hi.max(bhi[b]);
                r_n += counts[b];
            }
            if l_n == 0 || r_n == 0 {
                continue;
            }
            let cost = area(l_lo, l_hi) * l_n as f32 + area(r_lo, r_hi) * r_n as f32;
            if cost < best.0 {
                best = (cost, s);
            }
        }
        if best.0 >= area(lo, hi) * n as f32 && n <= 16 {
            return node;
        }
        let mid = if best.0.is_finite() && depth < SAH_DEPTH {
            // Partition stably by bin, so the tree does not depend on anything but the input.
            let (left, right): (Vec<u32>, Vec<u32>) = self.indices[start..end]
                .iter()
                .partition(|&&i| bin_of(centres[i as usize]) < best.1);
            let m = start + left.len();
            self.indices[start..m].copy_from_slice(&left);
            self.indices[m..end].copy_from_slice(&right);
            m
        } else {
            // All centroids in one bin, or deep enough that the depth bound needs halving:
            // split in the middle of a sort.
            self.indices[start..end].sort_by(|&a, &b| {
                centres[a as usize][axis]
                    .total_cmp(&centres[b as usize][axis])
                    .then(a.cmp(&b))
            });
            start + n / 2
        };
        self.split(boxes, centres, start, mid, depth + 1);
        let right = self.split(boxes, centres, mid, end, depth + 1);
        self.nodes[node].first = right as u32;
        self.nodes[node].count = 0;
        node
    }

    /// Visit the primitives whose boxes the ray `o + t d` meets within `(0, t_max)`, near boxes
    /// first. `visit(prim, t_max)` returns the new `t_max` (smaller to shrink the search) or
    /// `None` to stop the walk. Returns the number of nodes taken off the stack (the walk's
    /// work, counted by the renderer's statistics and its cost estimate).
    pub fn walk(
        &self,
        o: Vec3,
        d: Vec3,
        mut t_max: f32,
        mut visit: impl FnMut(u32, f32) -> Option<f32>,
    ) -> u64 {
        if self.nodes.is_empty() {
            return 0;
        }
        let inv = Vec3::ONE / d;
        let mut stack = [0u32; STACK];
        let mut sp = 1;
        let mut visited = 0;
        while sp > 0 {
            sp -= 1;
            visited += 1;
            let node = &self.nodes[stack[sp] as usize];
            if !slab(node, o, inv, t_max) {
                continue;
            }
            if node.count > 0 {
                for &i in &self.indices[node.first as usize..(node.first + node.count) as usize] {
                    match visit(i, t_max) {
                        Some(t) => t_max = t,
                        None => return visited,
                    }
                }
            } else {
                let left = stack[sp] + 1;
                let right = node.first;
                // Visit the nearer child first: push the farther one below it.
                let ln = &self.nodes[left as usize];
                let rn = &self.nodes[right as usize];
                let dl = entry(ln, o, inv);
                let dr = entry(rn, o, inv);
                // The depth bound of `build` keeps sp + 2 within the stack (see `STACK`).
                if dl <= dr {
                    stack[sp] = right;
                    stack[sp + 1] = left;
                } else {
                    stack[sp] = left;
                    stack[sp + 1] = right;
                }
                sp += 2;
            }
        }
        visited
    }
}

/// Per axis, the ray's parameter range inside the box's slab. A ray with a zero direction
/// component that lies exactly on one of the slab's planes gets `0 * inf = NaN` there: it is
/// inside that (closed) slab for every `t`, so the axis gives `(-inf, inf)`. (Left to `min` and
/// `max`, which drop NaN, such a ray missed both boxes that share the plane: a ray exactly along
/// the edge between two patches saw neither, a one-pixel seam in figure 7.)
#[inline]
fn slab_range(n: &BvhNode, o: Vec3, inv: Vec3) -> (Vec3, Vec3) {
    let t0 = (n.lo - o) * inv;
    let t1 = (n.hi - o) * inv;
    let on_plane = t0.is_nan_mask() | t1.is_nan_mask();
    (
        Vec3::select(on_plane, Vec3::NEG_INFINITY, t0.min(t1)),
        Vec3::select(on_plane, Vec3::INFINITY, t0.max(t1)),
    )
}

/// The ray's parameter range `(near, far)` inside the box `lo..hi` (`near > far`: missed), with
/// the same care for rays on a slab's plane as the walk (`inv` is `1 / d`).
#[inline]
pub fn box_range(lo: Vec3, hi: Vec3, o: Vec3, inv: Vec3) -> (f32, f32) {
    let (a, b) = slab_range(
        &BvhNode {
            lo,
            hi,
            first: 0,
            count: 0,
        },
        o,
        inv,
    );
    (a.max_element(), b.min_element())
}

fn entry(n: &BvhNode, o: Vec3, inv: Vec3) -> f32 {
    slab_range(n, o, inv).0.max_element()
}

fn slab(n: &BvhNode, o: Vec3, inv: Vec3, t_max: f32) -> bool {
    let (lo, hi) = slab_range(n, o, inv);
    let near = lo.max_element().max(0.0);
    let far = hi.min_element().min(t_max);
    near <= far * (1.0 + 4.0 * f32::EPSILON)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rng;

    #[test]
    fn a_ray_along_the_plane_two_boxes_share_meets_both() {
        // Regression (the seam of figure 7): a ray with no x component lying exactly on the
        // plane x = 1 that two boxes share gave 0 * inf = NaN on that axis, and both boxes were
        // skipped. On a box's face the ray is inside its closed slab: it must meet both, for
        // either sign of the zero component; a box off the plane is still missed. (Each box in
        // a tree of its own: the walk tests a node's box, not every box of a leaf.)
        let boxes = [
            (Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 1.0, 1.0)),
            (Vec3::new(1.0, 0.0, 0.0), Vec3::new(2.0, 1.0, 1.0)),
            (Vec3::new(1.5, 0.0, 0.0), Vec3::new(2.5, 1.0, 1.0)),
        ];
        let meets = |k: usize, d: Vec3| {
            let mut hit = false;
            Bvh::build(&boxes[k..k + 1]).walk(
                Vec3::new(1.0, 0.2, -1.0),
                d,
                f32::INFINITY,
                |_, t| {
                    hit = true;
                    Some(t)
                },
            );
            hit
        };
        for d in [Vec3::new(0.0, 0.3, 1.0), Vec3::new(-0.0, 0.3, 1.0)] {
            assert!(meets(0, d) && meets(1, d), "{d:?}");
            assert!(!meets(2, d), "{d:?}");
        }
    }

    #[test]
    fn walk_finds_every_box_a_brute_force_search_finds() {
        let mut rng = Rng::new(51);
        let boxes: Vec<(Vec3, Vec3)> = (0..2000)
            .map(|_| {
                let c = Vec3::new(
                    rng.range(0.0, 10.0) as f32,
                    rng.range(0.0, 10.0) as f32,
                    rng.range(0.0, 2.0) as f32,
                );
                let e = Vec3::new(
                    rng.range(0.01, 0.5) as f32,
                    rng.range(0.01, 0.5) as f32,
                    rng.range(0.01, 0.5) as f32,
                );
                (c - e, c + e)
            })
            .collect();
        let bvh = Bvh::build(&boxes);
        for _ in 0..500 {
            let o = Vec3::new(
                rng.range(-2.0, 12.0) as f32,
                rng.range(-2.0, 12.0) as f32,
                5.0,
            );
            let d = (Vec3::new(
                rng.range(0.0, 10.0) as f32,
                rng.range(0.0, 10.0) as f32,
                0.0,
            ) - o)
                .normalize();
            let mut seen = vec![false; boxes.len()];
            bvh.walk(o, d, f32::INFINITY, |i, t| {
                seen[i as usize] = true;
                Some(t)
            });
            let inv = Vec3::ONE / d;
            for (i, b) in boxes.iter().enumerate() {
                let n = BvhNode {
                    lo: b.0,
                    hi: b.1,
                    first: 0,
                    count: 1,
                };
                if slab(&n, o, inv, f32::INFINITY) {
                    assert!(seen[i], "box {i} missed");
                }
            }
        }
    }
}

//! Union-find (disjoint sets) over the indices `0..n` of a parent slice,
//! with path halving: the connected components of the fusion's candidate
//! pairs and of the evaluation's assignment graph. The callers keep the
//! parent vector (sized and reset by them, allocation kept across ticks)
//! and choose the root of a union, so the component labels they derive
//! depend only on the order of their unions.

/// An index type of a parent slice (`u32` or `usize`).
pub trait Node: Copy + Eq {
    /// As a slice index.
    fn index(self) -> usize;
}

impl Node for u32 {
    #[inline]
    fn index(self) -> usize {
        self as usize
    }
}

impl Node for usize {
    #[inline]
    fn index(self) -> usize {
        self
    }
}

/// The root of `x`'s set (`parent[r] == r`), halving the path on the way.
#[inline]
pub fn find<N: Node>(parent: &mut [N], mut x: N) -> N {
    while parent[x.index()] != x {
        let up = parent[parent[x.index()].index()];
        parent[x.index()] = up;
        x = up;
    }
    x
}

/// Joins the sets of `a` and `b` under the smaller root; returns false if
/// they were one set already.
#[inline]
pub fn union_min<N: Node + Ord>(parent: &mut [N], a: N, b: N) -> bool {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra == rb {
        return false;
    }
    parent[ra.max(rb).index()] = ra.min(rb);
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn components_and_roots() {
        let mut p: Vec<u32> = (0..6).collect();
        assert!(union_min(&mut p, 4, 1));
        assert!(union_min(&mut p, 5, 4));
        assert!(!union_min(&mut p, 1, 5));
        assert!(union_min(&mut p, 2, 3));
        let roots: Vec<u32> = (0..6).map(|i| find(&mut p, i)).collect();
        assert_eq!(roots, vec![0, 1, 2, 2, 1, 1]);
        let mut q: Vec<usize> = vec![0, 0, 1, 2];
        assert_eq!(find(&mut q, 3), 0);
        assert_eq!(q[3], 1, "path halved");
    }
}

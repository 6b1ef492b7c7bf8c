//! Plane geometry on the road frame: oriented footprints, segment and ray
//! intersection, angular extent.

use ipc_types::VehicleState;

/// Growth of [`Rect::bounds`] on every side, m: a micrometre, far above
/// the rounding of the slab test on road coordinates (5 km: ~1e-12 m) and
/// far below any footprint.
pub const BOX_MARGIN: f64 = 1e-6;

/// An oriented rectangle (a vehicle footprint, docs/model.md §1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    /// Centre, road frame.
    pub c: [f64; 2],
    /// Unit vector along the length (cos h, sin h).
    pub u: [f64; 2],
    /// Half length.
    pub hl: f64,
    /// Half width.
    pub hw: f64,
}

impl Rect {
    /// The footprint of `v`.
    pub fn of(v: &VehicleState) -> Rect {
        let (s, c) = v.heading.sin_cos();
        Rect {
            c: [v.x, v.y],
            u: [c, s],
            hl: 0.5 * v.length,
            hw: 0.5 * v.width,
        }
    }

    /// Half the diagonal: every point of the rectangle is within this
    /// distance of its centre.
    pub fn radius(&self) -> f64 {
        self.hl.hypot(self.hw)
    }

    /// The axis-aligned bounding box `[x_lo, x_hi, y_lo, y_hi]`, grown by
    /// [`BOX_MARGIN`] on every side: a point outside it is farther than
    /// the margin from the rectangle, so no rounding of [`Rect::entry`]
    /// (relative 1e-16 of road coordinates) can find it inside.
    pub fn bounds(&self) -> [f64; 4] {
        let ex = (self.u[0] * self.hl).abs() + (self.u[1] * self.hw).abs() + BOX_MARGIN;
        let ey = (self.u[1] * self.hl).abs() + (self.u[0] * self.hw).abs() + BOX_MARGIN;
        [
            self.c[0] - ex,
            self.c[0] + ex,
            self.c[1] - ey,
            self.c[1] + ey,
        ]
    }

    /// Point `p` in the rectangle's local frame (along, across).
    fn local(&self, p: [f64; 2]) -> [f64; 2] {
        let d = [p[0] - self.c[0], p[1] - self.c[1]];
        [
            d[0] * self.u[0] + d[1] * self.u[1],
            -d[0] * self.u[1] + d[1] * self.u[0],
        ]
    }

    /// The four corners, counter-clockwise.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let a = [self.u[0] * self.hl, self.u[1] * self.hl];
        let b = [-self.u[1] * self.hw, self.u[0] * self.hw];
        let c = self.c;
        [
            [c[0] + a[0] + b[0], c[1] + a[1] + b[1]],
            [c[0] - a[0] + b[0], c[1] - a[1] + b[1]],
            [c[0] - a[0] - b[0], c[1] - a[1] - b[1]],
            [c[0] + a[0] - b[0], c[1] + a[1] - b[1]],
        ]
    }

    /// True if `p` lies in the closed rectangle.
    pub fn contains(&self, p: [f64; 2]) -> bool {
        let l = self.local(p);
        l[0].abs() <= self.hl && l[1].abs() <= self.hw
    }

    /// Smallest t in [t0, t1] with `p + t d` in the closed rectangle
    /// (slab method in the local frame), or `None`.
    pub fn entry(&self, p: [f64; 2], d: [f64; 2], t0: f64, t1: f64) -> Option<f64> {
        let lp = self.local(p);
        let ld = [
            d[0] * self.u[0] + d[1] * self.u[1],
            -d[0] * self.u[1] + d[1] * self.u[0],
        ];
        let mut lo = t0;
        let mut hi = t1;
        for (o, dir, h) in [(lp[0], ld[0], self.hl), (lp[1], ld[1], self.hw)] {
            if dir.abs() < 1e-300 {
                if o.abs() > h {
                    return None;
                }
            } else {
                let a = (-h - o) / dir;
                let b = (h - o) / dir;
                let (a, b) = if a < b { (a, b) } else { (b, a) };
                lo = lo.max(a);
                hi = hi.min(b);
                if lo > hi {
                    return None;
                }
            }
        }
        Some(lo)
    }

    /// True if the closed segment from `a` to `b` touches the rectangle.
    pub fn hits_segment(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        self.entry(a, [b[0] - a[0], b[1] - a[1]], 0.0, 1.0)
            .is_some()
    }

    /// Angular extent of the rectangle seen from `p`, as (lo, hi) angles in
    /// radians relative to the direction from `p` to the centre (lo <= 0 <=
    /// hi), or `None` when `p` lies inside it.
    pub fn angular_extent(&self, p: [f64; 2]) -> Option<(f64, f64)> {
        if self.contains(p) {
            return None;
        }
        let r = [self.c[0] - p[0], self.c[1] - p[1]];
        let mut lo: f64 = 0.0;
        let mut hi: f64 = 0.0;
        for q in self.corners() {
            let v = [q[0] - p[0], q[1] - p[1]];
            let a = (r[0] * v[1] - r[1] * v[0]).atan2(r[0] * v[0] + r[1] * v[1]);
            lo = lo.min(a);
            hi = hi.max(a);
        }
        Some((lo, hi))
    }
}

/// Euclidean distance.
pub fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Rotates `v` by the angle `a`.
pub fn rotate(v: [f64; 2], a: f64) -> [f64; 2] {
    let (s, c) = a.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    fn rect(x: f64, y: f64, h: f64, l: f64, w: f64) -> Rect {
        let (s, c) = f64::sin_cos(h);
        Rect {
            c: [x, y],
            u: [c, s],
            hl: l / 2.0,
            hw: w / 2.0,
        }
    }

    #[test]
    fn segment_hits() {
        let r = rect(10.0, 0.0, 0.0, 4.0, 2.0);
        assert!(r.hits_segment([0.0, 0.0], [20.0, 0.0]));
        assert!(r.hits_segment([0.0, 0.99], [20.0, 0.99]));
        assert!(!r.hits_segment([0.0, 1.01], [20.0, 1.01]));
        assert!(
            !r.hits_segment([0.0, 0.0], [7.9, 0.0]),
            "segment ends before the rectangle"
        );
        assert!(r.hits_segment([0.0, 0.0], [8.1, 0.0]));
        // rotated by 90 degrees: now 2 m long in x, 4 m across
        let r = rect(10.0, 0.0, std::f64::consts::FRAC_PI_2, 4.0, 2.0);
        assert!(r.hits_segment([0.0, 1.9], [20.0, 1.9]));
        assert!(!r.hits_segment([0.0, 2.1], [20.0, 2.1]));
        assert!(!r.hits_segment([0.0, 0.0], [8.9, 0.0]));
    }

    #[test]
    fn extent_of_a_square() {
        let r = rect(10.0, 0.0, 0.0, 2.0, 2.0);
        let (lo, hi) = r.angular_extent([0.0, 0.0]).unwrap();
        // widest corners are the near ones at (9, +-1)
        assert!((hi - (1.0f64 / 9.0).atan()).abs() < 1e-12);
        assert!((lo + (1.0f64 / 9.0).atan()).abs() < 1e-12);
        assert!(r.angular_extent([10.0, 0.5]).is_none());
    }
}

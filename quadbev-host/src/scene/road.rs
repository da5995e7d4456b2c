//! The road: a straight line or a circular arc in the world, with lanes, markings, sidewalks and
//! an optional carpark, described in road coordinates `(s, l)`: arc length along the centre
//! line and lateral offset (positive to the left of the direction of increasing `s`).
//!
//! Lateral layout (right-hand traffic; the ego drives on the right, `l < 0`, towards `+s`):
//! `[-right_w - sidewalk, -right_w)` sidewalk, `[-right_w, 0)` the ego direction's lanes,
//! `[0, left_w]` the oncoming lanes, then the left sidewalk; beyond: verge (terrain), buildings
//! and trees. Lines: a double yellow centre line at `l = 0`, dashed white lines between lanes of
//! one direction (3 m paint, 6 m gap), solid white edge lines. A pedestrian crossing (zebra
//! stripes 0.5 m wide every 1 m, 4 m long) spans the road at `crossing_s`; stop lines 0.4 m
//! deep lie 2 m before it on each direction's lanes.

use crate::scene::classes::LaneKind;

/// Width of painted lines, metres.
pub const PAINT_W: f64 = 0.15;
/// Offset of each of the two yellow centre lines from `l = 0`, metres.
pub const YELLOW_GAP: f64 = 0.15;
/// Length of the pedestrian crossing along `s`, metres.
pub const CROSSING_LEN: f64 = 4.0;
/// Depth of a stop line along `s`, metres.
pub const STOP_LINE_DEPTH: f64 = 0.4;
/// Distance from a stop line to the crossing, metres.
pub const STOP_LINE_GAP: f64 = 2.0;

/// A carpark beside the road.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Carpark {
    /// Start along the road, metres.
    pub s0: f64,
    /// End along the road, metres.
    pub s1: f64,
    /// `true` on the left side.
    pub left: bool,
    /// Depth away from the sidewalk, metres.
    pub depth: f64,
}

/// The road geometry.
#[derive(Clone, Debug, PartialEq)]
pub struct Road {
    /// World position of `s = 0, l = 0`.
    pub origin: (f64, f64),
    /// Heading at `s = 0`, radians.
    pub heading0: f64,
    /// Curvature, 1/m (positive turns left; 0 = straight).
    pub curvature: f64,
    /// Lanes in the ego direction (right side).
    pub lanes_right: usize,
    /// Oncoming lanes (left side).
    pub lanes_left: usize,
    /// Lane width, metres.
    pub lane_width: f64,
    /// Sidewalk width, metres.
    pub sidewalk: f64,
    /// Start of the pedestrian crossing along `s`, if any.
    pub crossing_s: Option<f64>,
    /// Carpark, if any.
    pub carpark: Option<Carpark>,
}

/// The ground surface at a point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    /// Road asphalt.
    Road,
    /// Carpark asphalt.
    Carpark,
    /// Sidewalk.
    Sidewalk,
    /// Verge / grass.
    Terrain,
}

/// Paint on the road surface.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Paint {
    /// No paint.
    None,
    /// White paint (lines, crossing stripes, stop lines).
    White,
    /// Yellow paint (centre line).
    Yellow,
}

/// One lane line of the road: lateral offset and kind.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LaneLine {
    /// Lateral offset, metres.
    pub l: f64,
    /// Line kind.
    pub kind: LaneKind,
}

/// What lies on the ground at a point: surface, map layers, paint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GroundInfo {
    /// Surface material.
    pub surface: Surface,
    /// Inside the crossing rectangle.
    pub ped_crossing: bool,
    /// Inside a stop line.
    pub stop_line: bool,
    /// Paint at the point.
    pub paint: Paint,
}

impl Road {
    /// Width of the ego-direction half, metres.
    pub fn right_w(&self) -> f64 {
        self.lanes_right as f64 * self.lane_width
    }

    /// Width of the oncoming half, metres.
    pub fn left_w(&self) -> f64 {
        self.lanes_left as f64 * self.lane_width
    }

    /// Heading at arc length `s`.
    pub fn heading(&self, s: f64) -> f64 {
        self.heading0 + self.curvature * s
    }

    /// World position of road coordinates `(s, l)`.
    pub fn to_world(&self, s: f64, l: f64) -> (f64, f64) {
        let (s0, c0) = self.heading0.sin_cos();
        if self.curvature.abs() < 1e-9 {
            return (
                self.origin.0 + c0 * s - s0 * l,
                self.origin.1 + s0 * s + c0 * l,
            );
        }
        let r = 1.0 / self.curvature;
        let centre = (self.origin.0 - s0 * r, self.origin.1 + c0 * r);
        let (st, ct) = self.heading(s).sin_cos();
        (centre.0 + (r - l) * st, centre.1 - (r - l) * ct)
    }

    /// Road coordinates `(s, l)` of a world point (the branch of the arc nearest `s = 0`).
    pub fn to_road(&self, p: (f64, f64)) -> (f64, f64) {
        let (s0, c0) = self.heading0.sin_cos();
        let (dx, dy) = (p.0 - self.origin.0, p.1 - self.origin.1);
        if self.curvature.abs() < 1e-9 {
            return (c0 * dx + s0 * dy, -s0 * dx + c0 * dy);
        }
        let r = 1.0 / self.curvature;
        let centre = (self.origin.0 - s0 * r, self.origin.1 + c0 * r);
        let v = (p.0 - centre.0, p.1 - centre.1);
        let rho = r.signum() * (v.0 * v.0 + v.1 * v.1).sqrt();
        let l = r - rho;
        let theta = (v.0 / rho).atan2(-v.1 / rho);
        let mut dtheta = theta - self.heading0;
        while dtheta > std::f64::consts::PI {
            dtheta -= 2.0 * std::f64::consts::PI;
        }
        while dtheta <= -std::f64::consts::PI {
            dtheta += 2.0 * std::f64::consts::PI;
        }
        (dtheta / self.curvature, l)
    }

    /// The lane lines, right edge to left edge.
    pub fn lane_lines(&self) -> Vec<LaneLine> {
        self.lines().collect()
    }

    /// The lane lines without allocating (used per pixel by the renderer).
    fn lines(&self) -> impl Iterator<Item = LaneLine> + '_ {
        let lr = self.lanes_right as i64;
        let ll = self.lanes_left as i64;
        (-lr..=ll).map(move |k| LaneLine {
            l: k as f64 * self.lane_width,
            kind: if k == 0 {
                LaneKind::DoubleYellow
            } else if k == -lr || k == ll {
                LaneKind::SolidWhite
            } else {
                LaneKind::DashedWhite
            },
        })
    }

    /// Lateral centre of ego-direction lane `i` (0 = next to the centre line).
    pub fn right_lane_centre(&self, i: usize) -> f64 {
        -(i as f64 + 0.5) * self.lane_width
    }

    /// Lateral centre of oncoming lane `i` (0 = next to the centre line).
    pub fn left_lane_centre(&self, i: usize) -> f64 {
        (i as f64 + 0.5) * self.lane_width
    }

    /// Whether road coordinates `(s, l)` are inside the carpark.
    pub fn in_carpark(&self, s: f64, l: f64) -> bool {
        match self.carpark {
            Some(c) if s >= c.s0 && s < c.s1 => {
                let (edge, off) = if c.left {
                    (self.left_w() + self.sidewalk, l)
                } else {
                    (self.right_w() + self.sidewalk, -l)
                };
                off >= edge && off < edge + c.depth
            }
            _ => false,
        }
    }

    /// Whether `(s, l)` lies on a divider line of the map layer (centre line or a line between
    /// lanes of one direction, not the edges), with `half` metres of tolerance either side.
    pub fn on_divider(&self, s: f64, l: f64, half: f64) -> bool {
        if self.in_crossing(s) {
            return false;
        }
        self.lines().any(|line| {
            line.kind != LaneKind::SolidWhite && (l - line.l).abs() <= half.max(PAINT_W / 2.0)
        })
    }

    fn in_crossing(&self, s: f64) -> bool {
        self.crossing_s
            .is_some_and(|c| s >= c && s < c + CROSSING_LEN)
    }

    fn in_stop_line(&self, s: f64, l: f64) -> bool {
        let Some(c) = self.crossing_s else {
            return false;
        };
        let before = s >= c - STOP_LINE_GAP - STOP_LINE_DEPTH && s < c - STOP_LINE_GAP;
        let after = s >= c + CROSSING_LEN + STOP_LINE_GAP
            && s < c + CROSSING_LEN + STOP_LINE_GAP + STOP_LINE_DEPTH;
        (before && l >= -self.right_w() && l < 0.0) || (after && l >= 0.0 && l < self.left_w())
    }

    /// The ground at road coordinates `(s, l)`.
    pub fn ground(&self, s: f64, l: f64) -> GroundInfo {
        let on_road = l >= -self.right_w() && l <= self.left_w();
        let on_sidewalk =
            !on_road && l >= -self.right_w() - self.sidewalk && l <= self.left_w() + self.sidewalk;
        let surface = if on_road {
            Surface::Road
        } else if on_sidewalk {
            Surface::Sidewalk
        } else if self.in_carpark(s, l) {
            Surface::Carpark
        } else {
            Surface::Terrain
        };
        let ped_crossing = on_road && self.in_crossing(s);
        let stop_line = on_road && self.in_stop_line(s, l);
        let mut paint = Paint::None;
        if on_road {
            if ped_crossing {
                // Zebra stripes: 0.5 m paint every 1 m across the road.
                if (l + 100.0).rem_euclid(1.0) < 0.5 {
                    paint = Paint::White;
                }
            } else if stop_line {
                paint = Paint::White;
            } else {
                for line in self.lines() {
                    match line.kind {
                        LaneKind::DoubleYellow => {
                            let d = (l - line.l).abs();
                            if (d - YELLOW_GAP).abs() <= PAINT_W / 2.0 {
                                paint = Paint::Yellow;
                            }
                        }
                        LaneKind::SolidWhite => {
                            // Edge lines sit just inside the road.
                            let inside = if line.l < 0.0 {
                                line.l + PAINT_W
                            } else {
                                line.l - PAINT_W
                            };
                            if (l - inside).abs() <= PAINT_W / 2.0 {
                                paint = Paint::White;
                            }
                        }
                        LaneKind::DashedWhite => {
                            if (l - line.l).abs() <= PAINT_W / 2.0 && s.rem_euclid(9.0) < 3.0 {
                                paint = Paint::White;
                            }
                        }
                    }
                }
            }
        }
        GroundInfo {
            surface,
            ped_crossing,
            stop_line,
            paint,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn road(curvature: f64) -> Road {
        Road {
            origin: (10.0, -5.0),
            heading0: 0.3,
            curvature,
            lanes_right: 2,
            lanes_left: 1,
            lane_width: 3.5,
            sidewalk: 2.5,
            crossing_s: Some(30.0),
            carpark: Some(Carpark {
                s0: 50.0,
                s1: 80.0,
                left: true,
                depth: 20.0,
            }),
        }
    }

    #[test]
    fn road_coordinates_round_trip() {
        for k in [0.0, 1.0 / 300.0, -1.0 / 250.0] {
            let r = road(k);
            for &(s, l) in &[(0.0, 0.0), (40.0, -3.0), (-60.0, 7.5), (120.0, 20.0)] {
                let p = r.to_world(s, l);
                let (s2, l2) = r.to_road(p);
                assert!(
                    (s - s2).abs() < 1e-9 && (l - l2).abs() < 1e-9,
                    "{k} {s} {l}"
                );
            }
            // The heading is the direction of increasing s; l is to its left.
            let a = r.to_world(10.0, 0.0);
            let b = r.to_world(10.001, 0.0);
            let h = (b.1 - a.1).atan2(b.0 - a.0);
            assert!((h - r.heading(10.0)).abs() < 1e-5);
            let left = r.to_world(10.0, 1.0);
            let (sh, ch) = r.heading(10.0).sin_cos();
            assert!(((left.0 - a.0) - -sh).abs() < 1e-9 && ((left.1 - a.1) - ch).abs() < 1e-9);
        }
    }

    #[test]
    fn layout() {
        let r = road(0.0);
        assert_eq!(r.ground(0.0, -1.75).surface, Surface::Road);
        assert_eq!(r.ground(0.0, -1.75).paint, Paint::None);
        assert_eq!(r.ground(0.0, -8.0).surface, Surface::Sidewalk);
        assert_eq!(r.ground(0.0, 4.0).surface, Surface::Sidewalk);
        assert_eq!(r.ground(0.0, 7.0).surface, Surface::Terrain);
        assert_eq!(r.ground(60.0, 7.0).surface, Surface::Carpark);
        assert_eq!(r.ground(0.0, 0.15).paint, Paint::Yellow);
        assert_eq!(r.ground(0.0, -3.5).paint, Paint::White); // dashed, painted at s mod 9 < 3
        assert_eq!(r.ground(4.0, -3.5).paint, Paint::None); // gap
        let cross = r.ground(31.0, -1.8);
        assert!(cross.ped_crossing && cross.paint == Paint::White);
        assert!(r.ground(27.8, -1.0).stop_line);
        assert!(!r.ground(27.8, 1.0).stop_line);
        assert!(r.ground(36.1, 1.0).stop_line);
        assert!(r.on_divider(0.0, 0.0, 0.25));
        assert!(r.on_divider(5.0, -3.5, 0.25));
        assert!(!r.on_divider(0.0, -7.0, 0.25));
        let kinds: Vec<_> = r.lane_lines().iter().map(|l| l.kind).collect();
        assert_eq!(
            kinds,
            [
                LaneKind::SolidWhite,
                LaneKind::DashedWhite,
                LaneKind::DoubleYellow,
                LaneKind::SolidWhite
            ]
        );
    }
}

//! The rendered synthetic world: what each camera of the rig sees along the ground truth.
//!
//! A [`Scene`] is built once per sequence from its ground truth and a seed: a two-lane road that
//! follows the driven path (the vehicle in the right lane; dashed centre line, solid edge lines,
//! asphalt texture), kerbs and pavements, textured grass, buildings with windows, and poles with
//! street lamps along both sides, over a sky with clouds. The ground is a height field that
//! follows the road's grade. [`render`] ray-casts one camera image through pinhole intrinsics
//! from `T_world_cam`; a [`Condition`] changes the pixels: rain lowers contrast, blurs, draws
//! streaks and puts droplets on some lenses; night is dark, lit by the headlights (for forward
//! cameras), street lamps and windows, with sensor noise and motion blur; a glare burst (tied to
//! the measurement model's failure bursts) over-exposes the frame. Every random choice is a hash
//! of the scene seed and world or frame coordinates, so a frame's bytes depend only on the seed,
//! the pose and the frame's own key, never on rendering order or threads.

use crate::model::Condition;
use aftvo_core::Pose;
use aftvo_core::Trajectory;
use aftvo_core::dataset::Intrinsics;
use nalgebra::Vector3;

/// Road geometry, m.
const LANE_W: f64 = 3.5;
/// Cell size of the road map, m.
const CELL: f64 = 0.5;
/// Cells per tile side (a power of two: `tile_of` shifts by 6).
const TILE: i64 = 64;
/// How far from the path the road map is kept, m.
const BAND: f64 = 40.0;
/// Distance at which the world fades into haze, m.
const FAR: f64 = 160.0;

/// `x.floor()` without a libm call (the portable build has no SSE4.1 rounding instruction).
#[inline]
fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

fn hash(mut x: u64) -> u64 {
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51afd7ed558ccd);
    x ^= x >> 33;
    x = x.wrapping_mul(0xc4ceb9fe1a85ec53);
    x ^ (x >> 33)
}

fn hash3(seed: u64, a: i64, b: i64) -> u64 {
    hash(
        seed ^ (a as u64).wrapping_mul(0x9E3779B97F4A7C15)
            ^ (b as u64).wrapping_mul(0xC2B2AE3D27D4EB4F).rotate_left(31),
    )
}

/// Uniform in [0, 1) from a hash.
fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in [0, 1) at `(x, y)` (lattice spacing 1).
fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (xf, yf) = (floor(x), floor(y));
    let (ix, iy) = (xf as i64, yf as i64);
    let (fx, fy) = (x - xf, y - yf);
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (s(fx), s(fy));
    let v = |dx: i64, dy: i64| unit(hash3(seed, ix + dx, iy + dy));
    let a = v(0, 0) + (v(1, 0) - v(0, 0)) * sx;
    let b = v(0, 1) + (v(1, 1) - v(0, 1)) * sx;
    a + (b - a) * sy
}

/// Two octaves of value noise at `scale` metres.
fn fbm(seed: u64, x: f64, y: f64, scale: f64) -> f64 {
    0.65 * value_noise(seed, x / scale, y / scale)
        + 0.35 * value_noise(seed ^ 0x5bd1, 2.7 * x / scale, 2.7 * y / scale)
}

type Rgb = [f64; 3];

/// The road map: tiles of `TILE × TILE` cells over the path's bounding box, allocated where the
/// road passes.
#[derive(Default)]
struct Tiles {
    tx0: i64,
    ty0: i64,
    nx: i64,
    ny: i64,
    tiles: Vec<Option<Box<[Cell]>>>,
}

impl Tiles {
    fn covering(x0: f64, y0: f64, x1: f64, y1: f64) -> Tiles {
        let t = |v: f64| (floor(v / CELL) as i64).div_euclid(TILE);
        let (tx0, ty0, tx1, ty1) = (t(x0), t(y0), t(x1), t(y1));
        let (nx, ny) = (tx1 - tx0 + 1, ty1 - ty0 + 1);
        Tiles {
            tx0,
            ty0,
            nx,
            ny,
            tiles: (0..nx * ny).map(|_| None).collect(),
        }
    }

    fn slot(&self, key: (i64, i64)) -> Option<usize> {
        let (x, y) = (key.0 - self.tx0, key.1 - self.ty0);
        (x >= 0 && y >= 0 && x < self.nx && y < self.ny).then(|| (y * self.nx + x) as usize)
    }

    fn get(&self, key: &(i64, i64)) -> Option<&[Cell]> {
        self.slot(*key).and_then(|i| self.tiles[i].as_deref())
    }

    fn entry(&mut self, key: (i64, i64)) -> Option<&mut [Cell]> {
        let i = self.slot(key)?;
        Some(
            self.tiles[i]
                .get_or_insert_with(|| vec![EMPTY; (TILE * TILE) as usize].into_boxed_slice()),
        )
    }
}

fn mix(a: Rgb, b: Rgb, t: f64) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn scale(a: Rgb, k: f64) -> Rgb {
    [a[0] * k, a[1] * k, a[2] * k]
}

fn add(a: Rgb, b: Rgb) -> Rgb {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// One cell of the road map: signed lateral offset from the path (left positive), arc length
/// along it, and the ground height there.
#[derive(Clone, Copy)]
struct Cell {
    lateral: f32,
    along: f32,
    height: f32,
}

const EMPTY: Cell = Cell {
    lateral: f32::INFINITY,
    along: 0.0,
    height: 0.0,
};

/// A box (building) or a vertical cylinder (pole) in the world.
#[derive(Clone, Debug)]
enum Shape {
    /// Centre of the base, heading, half length (along), half depth, height.
    Box {
        c: Vector3<f64>,
        cos: f64,
        sin: f64,
        hx: f64,
        hy: f64,
        h: f64,
    },
    /// Base centre, radius, height.
    Pole { c: Vector3<f64>, r: f64, h: f64 },
}

#[derive(Clone, Debug)]
struct Object {
    shape: Shape,
    color: Rgb,
    /// Seed of its texture (windows, lit windows).
    seed: u64,
}

impl Object {
    /// The corners of its bounding box.
    fn corners(&self) -> [Vector3<f64>; 8] {
        let (c, ax, ay, h) = match &self.shape {
            Shape::Box {
                c,
                cos,
                sin,
                hx,
                hy,
                h,
            } => (
                *c,
                Vector3::new(*cos, *sin, 0.0) * *hx,
                Vector3::new(-*sin, *cos, 0.0) * *hy,
                *h,
            ),
            Shape::Pole { c, r, h } => (*c, Vector3::x() * *r, Vector3::y() * *r, *h),
        };
        let mut out = [Vector3::zeros(); 8];
        for (k, o) in out.iter_mut().enumerate() {
            let sx = if k & 1 == 0 { -1.0 } else { 1.0 };
            let sy = if k & 2 == 0 { -1.0 } else { 1.0 };
            let z = if k & 4 == 0 { 0.0 } else { h };
            *o = c + ax * sx + ay * sy + Vector3::new(0.0, 0.0, z);
        }
        out
    }
}

/// A point light (a street lamp), for night.
#[derive(Clone, Copy, Debug)]
struct Lamp {
    p: Vector3<f64>,
}

/// The procedural world of one sequence.
pub struct Scene {
    seed: u64,
    tiles: Tiles,
    objects: Vec<Object>,
    lamps: Vec<Lamp>,
    /// Ground height far from the road.
    base_height: f64,
    /// Direction towards the sun (daylight shading, glare).
    sun: Vector3<f64>,
}

/// What changes one frame beyond the scene and the camera's pose.
#[derive(Debug, Clone, Default)]
pub struct FrameEffects {
    /// The camera's pose a short exposure earlier (night motion blur), if known.
    pub earlier_pose: Option<Pose>,
    /// The body pose at the frame (for the headlights), if the camera is on a vehicle.
    pub body_pose: Option<Pose>,
    /// Over-exposure of a glare burst in [0, 1] (0: none).
    pub glare: f64,
    /// Seed of this frame's noise, streaks and glare (a hash of sequence, camera, frame).
    pub key: u64,
    /// Seed of this camera's lens (which droplets it carries in rain), fixed per sequence.
    pub lens: u64,
}

impl Scene {
    /// The world around `truth` (body poses, z up), its random parts drawn from `seed`.
    pub fn new(truth: &Trajectory, seed: u64) -> Scene {
        let mut scene = Scene {
            seed,
            tiles: Tiles::default(),
            objects: Vec::new(),
            lamps: Vec::new(),
            base_height: 0.0,
            sun: Vector3::new(0.4, 0.3, 0.55).normalize(),
        };
        // The path, resampled every metre of arc length.
        let mut path: Vec<(Vector3<f64>, f64)> = Vec::new();
        for p in &truth.poses {
            let t = p.translation;
            match path.last() {
                Some((q, s)) => {
                    let d = (t - q).xy().norm();
                    if d >= 1.0 {
                        path.push((t, s + d));
                    }
                }
                None => path.push((t, 0.0)),
            }
        }
        if let Some(last) = truth.poses.last()
            && path.len() == 1
        {
            // A standing vehicle: a short straight road along its heading.
            let fwd = last.rotation * Vector3::x();
            let p = last.translation;
            path = (-20..=20)
                .map(|k| (p + fwd * k as f64, (k + 20) as f64))
                .collect();
        }
        if path.is_empty() {
            return scene;
        }
        // Extend both ends straight by 60 m so that the road does not end in view.
        let ext = |a: Vector3<f64>, b: Vector3<f64>| {
            let d = (b - a).xy();
            let n = d.norm();
            if n > 1e-9 {
                Vector3::new(d.x / n, d.y / n, 0.0)
            } else {
                Vector3::x()
            }
        };
        if path.len() >= 2 {
            let (a0, a1) = (path[0].0, path[1].0);
            let dir = ext(a1, a0);
            let s0 = path[0].1;
            let mut head: Vec<(Vector3<f64>, f64)> = (1..=60)
                .rev()
                .map(|k| (a0 + dir * k as f64, s0 - k as f64))
                .collect();
            let n = path.len();
            let (b0, b1) = (path[n - 2].0, path[n - 1].0);
            let dir = ext(b0, b1);
            let s1 = path[n - 1].1;
            let tail: Vec<(Vector3<f64>, f64)> = (1..=60)
                .map(|k| (b1 + dir * k as f64, s1 + k as f64))
                .collect();
            head.extend(path);
            head.extend(tail);
            path = head;
        }
        scene.base_height = path.iter().map(|p| p.0.z).sum::<f64>() / path.len() as f64;
        let (mut x0, mut y0, mut x1, mut y1) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        for (p, _) in &path {
            x0 = x0.min(p.x);
            y0 = y0.min(p.y);
            x1 = x1.max(p.x);
            y1 = y1.max(p.y);
        }
        scene.tiles = Tiles::covering(
            x0 - BAND - 1.0,
            y0 - BAND - 1.0,
            x1 + BAND + 1.0,
            y1 + BAND + 1.0,
        );
        // The body origin is on the road surface (the vehicle's reference point): the road
        // height is the path's.
        for w in path.windows(2) {
            scene.rasterise_segment(w[0], w[1]);
        }
        scene.place_objects(&path);
        scene
    }

    fn tile_of(x: f64, y: f64) -> ((i64, i64), usize) {
        let (cx, cy) = (floor(x / CELL) as i64, floor(y / CELL) as i64);
        // TILE is 64: floor division and remainder by shifts and masks.
        let (tx, ty) = (cx >> 6, cy >> 6);
        let (ix, iy) = (cx & 63, cy & 63);
        ((tx, ty), (iy * TILE + ix) as usize)
    }

    fn rasterise_segment(&mut self, a: (Vector3<f64>, f64), b: (Vector3<f64>, f64)) {
        let (pa, pb) = (a.0, b.0);
        let d = (pb - pa).xy();
        let len2 = d.norm_squared().max(1e-12);
        let (x0, x1) = (pa.x.min(pb.x) - BAND, pa.x.max(pb.x) + BAND);
        let (y0, y1) = (pa.y.min(pb.y) - BAND, pa.y.max(pb.y) + BAND);
        let (cx0, cx1) = ((x0 / CELL).floor() as i64, (x1 / CELL).ceil() as i64);
        let (cy0, cy1) = ((y0 / CELL).floor() as i64, (y1 / CELL).ceil() as i64);
        for cy in cy0..=cy1 {
            for cx in cx0..=cx1 {
                let (x, y) = ((cx as f64 + 0.5) * CELL, (cy as f64 + 0.5) * CELL);
                let v = nalgebra::Vector2::new(x - pa.x, y - pa.y);
                let u = (v.dot(&d) / len2).clamp(0.0, 1.0);
                let foot = nalgebra::Vector2::new(pa.x, pa.y) + d * u;
                let off = nalgebra::Vector2::new(x, y) - foot;
                let dist = off.norm();
                if dist > BAND {
                    continue;
                }
                let cross = d.x * off.y - d.y * off.x;
                let lateral = dist.copysign(if cross == 0.0 { 1.0 } else { cross });
                let (key, idx) = Self::tile_of(x, y);
                let Some(tile) = self.tiles.entry(key) else {
                    continue;
                };
                let c = &mut tile[idx];
                if (lateral.abs() as f32) < c.lateral.abs() {
                    *c = Cell {
                        lateral: lateral as f32,
                        along: (a.1 + (b.1 - a.1) * u) as f32,
                        height: (pa.z + (pb.z - pa.z) * u) as f32,
                    };
                }
            }
        }
    }

    fn cell(&self, x: f64, y: f64) -> Cell {
        let (key, idx) = Self::tile_of(x, y);
        self.tiles.get(&key).map_or(EMPTY, |t| t[idx])
    }

    /// Lateral offset from the path, arc length and ground height at `(x, y)`, bilinear between
    /// cells (`None` far from the road).
    fn road_at(&self, x: f64, y: f64) -> Option<(f64, f64, f64)> {
        let (gx, gy) = (x / CELL - 0.5, y / CELL - 0.5);
        let (bx, by) = (floor(gx), floor(gy));
        let (fx, fy) = (gx - bx, gy - by);
        let mut acc = [0.0; 3];
        let mut wsum = 0.0;
        for (dx, dy, w) in [
            (0.0, 0.0, (1.0 - fx) * (1.0 - fy)),
            (1.0, 0.0, fx * (1.0 - fy)),
            (0.0, 1.0, (1.0 - fx) * fy),
            (1.0, 1.0, fx * fy),
        ] {
            let c = self.cell((bx + dx + 0.5) * CELL, (by + dy + 0.5) * CELL);
            if !c.lateral.is_finite() {
                continue;
            }
            acc[0] += w * c.lateral as f64;
            acc[1] += w * c.along as f64;
            acc[2] += w * c.height as f64;
            wsum += w;
        }
        if wsum < 1e-9 {
            return None;
        }
        // Neighbours on either side of a tight bend disagree on the arc length: keep the
        // nearest cell's then.
        let near = self.cell(x, y);
        let along = if near.lateral.is_finite() && (acc[1] / wsum - near.along as f64).abs() > 2.0 {
            near.along as f64
        } else {
            acc[1] / wsum
        };
        Some((acc[0] / wsum, along, acc[2] / wsum))
    }

    fn ground_height(&self, x: f64, y: f64) -> f64 {
        self.road_at(x, y).map_or(self.base_height, |r| r.2)
    }

    /// The ground height of the nearest cell (the ray's fixed-point steps).
    fn ground_height_near(&self, x: f64, y: f64) -> f64 {
        let c = self.cell(x, y);
        if c.lateral.is_finite() {
            c.height as f64
        } else {
            self.base_height
        }
    }

    /// Whether a point is farther than `margin` beyond the road's edges.
    fn clear_of_road(&self, x: f64, y: f64, margin: f64) -> bool {
        let c = self.cell(x, y);
        !c.lateral.is_finite() || (c.lateral as f64 - LANE_W / 2.0).abs() > LANE_W + margin
    }

    fn place_objects(&mut self, path: &[(Vector3<f64>, f64)]) {
        let seed = self.seed;
        let mut k = 0u64;
        // A point `off` to the left of the road's centre (which is LANE_W/2 left of the path).
        let at = |i: usize,
                  along: f64,
                  off: f64|
         -> Option<(nalgebra::Vector2<f64>, nalgebra::Vector2<f64>)> {
            let (p, q) = (path[i].0, path[(i + 1).min(path.len() - 1)].0);
            let d = (q - p).xy();
            if d.norm() < 1e-9 {
                return None;
            }
            let dir = d.normalize();
            let left = nalgebra::Vector2::new(-dir.y, dir.x);
            Some((p.xy() + dir * along + left * (LANE_W / 2.0 + off), dir))
        };
        for side in [1.0f64, -1.0] {
            // Buildings: a row 3–11 m beyond the pavement, with gaps.
            let mut s = 0usize;
            while s + 2 < path.len() {
                k += 1;
                let h = |j: u64| unit(hash(seed ^ hash(k * 31 + j)));
                let len = 8.0 + 17.0 * h(1);
                let gap = 2.0 + 10.0 * h(2);
                let i = (s + (len / 2.0) as usize).min(path.len() - 2);
                let depth = 6.0 + 8.0 * h(3);
                let off = side * (LANE_W + 2.5 + 3.0 + 8.0 * h(4) + depth / 2.0);
                if let Some((c, dir)) = at(i, 0.0, off) {
                    let left = nalgebra::Vector2::new(-dir.y, dir.x);
                    let (hx, hy) = (len / 2.0, depth / 2.0);
                    let ok = [
                        (-1.0, -1.0),
                        (1.0, -1.0),
                        (1.0, 1.0),
                        (-1.0, 1.0),
                        (0.0, 0.0),
                    ]
                    .iter()
                    .all(|(a, b)| {
                        let pt = c + dir * (a * hx) + left * (b * hy);
                        self.clear_of_road(pt.x, pt.y, 2.5)
                    });
                    if ok && h(6) > 0.12 {
                        let base = self.ground_height(path[i].0.x, path[i].0.y) - 0.5;
                        let tint = [0.45, 0.55, 0.65, 0.75][(hash(k ^ seed) % 4) as usize];
                        let color = mix(
                            [tint, tint * 0.9, tint * 0.8],
                            [0.6 * h(7) + 0.2, 0.5 * h(8) + 0.2, 0.5 * h(9) + 0.2],
                            0.4,
                        );
                        self.objects.push(Object {
                            shape: Shape::Box {
                                c: Vector3::new(c.x, c.y, base),
                                cos: dir.x,
                                sin: dir.y,
                                hx,
                                hy,
                                h: 5.5 + 20.0 * h(5).powi(2),
                            },
                            color,
                            seed: hash(seed ^ k),
                        });
                    }
                }
                s += (len + gap) as usize;
            }
            // Poles with lamps every 18–30 m on the pavement, and boxes (kiosks, parked vans)
            // beside some of them.
            let mut s = 5usize;
            while s + 2 < path.len() {
                k += 1;
                let h = |j: u64| unit(hash(seed ^ hash(k * 37 + j)));
                if let Some((c, _)) = at(s, 0.0, side * (LANE_W + 1.2))
                    && self.clear_of_road(c.x, c.y, 0.5)
                {
                    let base = self.ground_height(c.x, c.y);
                    self.objects.push(Object {
                        shape: Shape::Pole {
                            c: Vector3::new(c.x, c.y, base),
                            r: 0.15,
                            h: 6.5,
                        },
                        color: [0.3, 0.3, 0.32],
                        seed: hash(seed ^ k ^ 0x77),
                    });
                    self.lamps.push(Lamp {
                        p: Vector3::new(c.x, c.y, base + 6.3),
                    });
                }
                if h(3) < 0.35
                    && let Some((b, dir)) = at(s, 6.0, side * (LANE_W + 3.5))
                    && self.clear_of_road(b.x, b.y, 1.5)
                {
                    let base = self.ground_height(b.x, b.y);
                    self.objects.push(Object {
                        shape: Shape::Box {
                            c: Vector3::new(b.x, b.y, base),
                            cos: dir.x,
                            sin: dir.y,
                            hx: 1.0 + 1.5 * h(7),
                            hy: 0.9,
                            h: 1.6 + 1.0 * h(8),
                        },
                        color: [0.7 * h(4) + 0.2, 0.7 * h(5) + 0.1, 0.7 * h(6) + 0.1],
                        seed: hash(seed ^ k ^ 0x99),
                    });
                }
                s += 18 + (12.0 * h(1)) as usize;
            }
        }
    }

    /// Adds a box (tests place markers with it).
    pub fn add_marker(&mut self, at: Vector3<f64>, half: f64, color: [f64; 3]) {
        self.objects.push(Object {
            shape: Shape::Box {
                c: Vector3::new(at.x, at.y, at.z - half),
                cos: 1.0,
                sin: 0.0,
                hx: half,
                hy: half,
                h: 2.0 * half,
            },
            color,
            seed: 0,
        });
    }

    /// A scene with nothing but ground (`height`) and sky, for tests.
    pub fn empty(seed: u64, height: f64) -> Scene {
        Scene {
            seed,
            tiles: Tiles::default(),
            objects: Vec::new(),
            lamps: Vec::new(),
            base_height: height,
            sun: Vector3::new(0.4, 0.3, 0.55).normalize(),
        }
    }

    /// The number of objects (buildings, poles, boxes).
    pub fn object_count(&self) -> usize {
        self.objects.len()
    }
}

/// What a ray hits.
enum Hit {
    Sky,
    Ground {
        p: Vector3<f64>,
        dist: f64,
    },
    Object {
        i: usize,
        p: Vector3<f64>,
        n: Vector3<f64>,
        dist: f64,
    },
}

#[allow(clippy::too_many_arguments)]
fn ray_box(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    c: &Vector3<f64>,
    cos: f64,
    sin: f64,
    hx: f64,
    hy: f64,
    h: f64,
) -> Option<(f64, Vector3<f64>)> {
    // Into the box's frame: x along its heading, origin at the base centre.
    let rel = o - c;
    let lo = Vector3::new(rel.x * cos + rel.y * sin, -rel.x * sin + rel.y * cos, rel.z);
    let ld = Vector3::new(d.x * cos + d.y * sin, -d.x * sin + d.y * cos, d.z);
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    let mut axis = 0;
    let mut sign = 1.0;
    for (k, (mn, mx)) in [(-hx, hx), (-hy, hy), (0.0, h)].into_iter().enumerate() {
        if ld[k].abs() < 1e-12 {
            if lo[k] < mn || lo[k] > mx {
                return None;
            }
            continue;
        }
        let (mut a, mut b) = ((mn - lo[k]) / ld[k], (mx - lo[k]) / ld[k]);
        let mut s = -1.0;
        if a > b {
            std::mem::swap(&mut a, &mut b);
            s = 1.0;
        }
        if a > t0 {
            t0 = a;
            axis = k;
            sign = s;
        }
        t1 = t1.min(b);
        if t0 > t1 {
            return None;
        }
    }
    if t0 <= 1e-6 {
        return None;
    }
    let mut ln = Vector3::zeros();
    ln[axis] = sign;
    let n = Vector3::new(ln.x * cos - ln.y * sin, ln.x * sin + ln.y * cos, ln.z);
    Some((t0, n))
}

fn ray_pole(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    c: &Vector3<f64>,
    r: f64,
    h: f64,
) -> Option<(f64, Vector3<f64>)> {
    let (ox, oy) = (o.x - c.x, o.y - c.y);
    let a = d.x * d.x + d.y * d.y;
    if a < 1e-12 {
        return None;
    }
    let b = 2.0 * (ox * d.x + oy * d.y);
    let cc = ox * ox + oy * oy - r * r;
    let disc = b * b - 4.0 * a * cc;
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / (2.0 * a);
    if t <= 1e-6 {
        return None;
    }
    let z = o.z + t * d.z - c.z;
    if !(0.0..=h).contains(&z) {
        return None;
    }
    let n = Vector3::new(ox + t * d.x, oy + t * d.y, 0.0) / r;
    Some((t, n))
}

impl Scene {
    /// Objects that a camera at `o` looking along `fwd` with half-angle `half_fov` (radians, of
    /// the image's diagonal) can see within the haze distance, with their bounding spheres.
    fn visible(
        &self,
        o: &Vector3<f64>,
        fwd: &Vector3<f64>,
        half_fov: f64,
    ) -> Vec<(usize, Vector3<f64>, f64)> {
        self.objects
            .iter()
            .enumerate()
            .filter_map(|(i, ob)| {
                let (centre, radius) = match &ob.shape {
                    Shape::Box { c, hx, hy, h, .. } => (
                        c + Vector3::new(0.0, 0.0, h / 2.0),
                        (hx * hx + hy * hy + h * h / 4.0).sqrt(),
                    ),
                    Shape::Pole { c, r, h } => (
                        c + Vector3::new(0.0, 0.0, h / 2.0),
                        (r * r + h * h / 4.0).sqrt(),
                    ),
                };
                let v = centre - o;
                let dist = v.norm();
                if dist - radius > FAR {
                    return None;
                }
                // Outside the view cone widened by the sphere's angular radius.
                if dist > radius {
                    let ang = (radius / dist).asin();
                    let cos = (v.dot(fwd) / dist).clamp(-1.0, 1.0);
                    if cos.acos() > half_fov + ang {
                        return None;
                    }
                }
                Some((i, centre, radius))
            })
            .collect()
    }

    fn trace(
        &self,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        near: &[(usize, Vector3<f64>, f64)],
    ) -> Hit {
        let mut best: Option<(f64, usize, Vector3<f64>)> = None;
        for &(i, centre, radius) in near {
            // The bounding sphere first.
            let v = centre - o;
            let along = v.dot(d);
            if along < -radius || v.norm_squared() - along * along > radius * radius {
                continue;
            }
            if best.is_some_and(|b| along - radius > b.0) {
                continue;
            }
            let hit = match &self.objects[i].shape {
                Shape::Box {
                    c,
                    cos,
                    sin,
                    hx,
                    hy,
                    h,
                } => ray_box(o, d, c, *cos, *sin, *hx, *hy, *h),
                Shape::Pole { c, r, h } => ray_pole(o, d, c, *r, *h),
            };
            if let Some((t, n)) = hit
                && best.is_none_or(|b| t < b.0)
            {
                best = Some((t, i, n));
            }
        }
        // The ground: a height field, solved by fixed-point steps from the plane through the
        // camera's ground height.
        let mut ground: Option<f64> = None;
        if d.z < -1e-6 {
            let mut hgt = self.ground_height_near(o.x, o.y);
            let mut t = (hgt - o.z) / d.z;
            for step in 0..2 {
                if t.is_nan() || t <= 0.0 || t > FAR * 2.0 {
                    break;
                }
                let p = o + d * t;
                hgt = if step == 1 {
                    self.ground_height(p.x, p.y)
                } else {
                    self.ground_height_near(p.x, p.y)
                };
                t = (hgt - o.z) / d.z;
            }
            if t > 0.0 && t.is_finite() {
                ground = Some(t);
            }
        }
        match (best, ground) {
            (Some((t, i, n)), g) if g.is_none_or(|g| t < g) => Hit::Object {
                i,
                p: o + d * t,
                n,
                dist: t,
            },
            (_, Some(t)) => Hit::Ground {
                p: o + d * t,
                dist: t,
            },
            _ => Hit::Sky,
        }
    }

    /// Albedo of the ground at `p`, and whether it is road (for the headlights' reflection).
    fn ground_color(&self, p: &Vector3<f64>, dist: f64) -> Rgb {
        let s = self.seed;
        let fine = if dist < 25.0 {
            fbm(s ^ 1, p.x, p.y, 0.35)
        } else {
            0.5
        };
        let coarse = value_noise(s ^ 2, p.x / 4.0, p.y / 4.0);
        match self.road_at(p.x, p.y) {
            Some((lat, along, _)) => {
                // Lateral offset from the road's centre (the path is the right lane's centre).
                let x = lat - LANE_W / 2.0;
                let half = LANE_W;
                if x.abs() < half {
                    let asphalt = 0.22 + 0.10 * fine + 0.06 * coarse;
                    let mut c = [asphalt, asphalt, asphalt * 1.03];
                    let edge = (x.abs() - (half - 0.35)).abs() < 0.08;
                    let dash = x.abs() < 0.07 && along.rem_euclid(9.0) < 3.0;
                    if edge || dash {
                        c = mix(c, [0.85, 0.85, 0.8], 0.9);
                    }
                    c
                } else if x.abs() < half + 2.5 {
                    // Kerb, then pavement slabs.
                    let kerb = x.abs() < half + 0.25;
                    let (u, v) = (x.abs() - half, along);
                    let joint = u.rem_euclid(1.0) < 0.04 || v.rem_euclid(1.0) < 0.04;
                    let g = if kerb {
                        0.62
                    } else if joint {
                        0.35
                    } else {
                        0.5 + 0.08 * fine
                    };
                    [g, g * 0.98, g * 0.95]
                } else {
                    self.grass(p, fine, coarse)
                }
            }
            None => self.grass(p, fine, coarse),
        }
    }

    fn grass(&self, p: &Vector3<f64>, fine: f64, coarse: f64) -> Rgb {
        let patch = fbm(self.seed ^ 3, p.x, p.y, 9.0);
        let g = mix([0.16, 0.30, 0.10], [0.34, 0.31, 0.16], patch);
        scale(g, 0.75 + 0.3 * fine + 0.2 * coarse)
    }

    fn object_color(
        &self,
        ob: &Object,
        p: &Vector3<f64>,
        n: &Vector3<f64>,
        night: bool,
    ) -> (Rgb, Rgb) {
        match &ob.shape {
            Shape::Box {
                c, cos, sin, hx, h, ..
            } => {
                // Facade coordinates: u along the face, v up.
                let rel = p - c;
                let along = rel.x * cos + rel.y * sin;
                let across = -rel.x * sin + rel.y * cos;
                let u = if (n.x * cos + n.y * sin).abs() > 0.5 {
                    across
                } else {
                    along
                };
                let v = rel.z;
                if n.z > 0.5 {
                    return (scale(ob.color, 0.7), [0.0; 3]);
                }
                let big = *h > 4.0;
                if big {
                    let (wu, wv) = (u.rem_euclid(3.0), v.rem_euclid(3.2));
                    let window = (0.6..2.4).contains(&wu) && (0.9..2.4).contains(&wv) && v > 1.0;
                    let col = (floor(u / 3.0) as i64, floor(v / 3.2) as i64);
                    let hh = hash3(ob.seed, col.0, col.1);
                    if window {
                        let lit = night && unit(hh) < 0.3;
                        let glass = [0.12 + 0.1 * unit(hh >> 7), 0.15, 0.2];
                        let emit = if lit { [0.9, 0.75, 0.4] } else { [0.0; 3] };
                        return (glass, emit);
                    }
                    let brick = fbm(ob.seed, u, v, 0.6);
                    return (scale(ob.color, 0.8 + 0.35 * brick), [0.0; 3]);
                }
                let stripe = ((along + hx) * 1.3).rem_euclid(2.0) < 0.2;
                (scale(ob.color, if stripe { 0.6 } else { 1.0 }), [0.0; 3])
            }
            Shape::Pole { .. } => (ob.color, [0.0; 3]),
        }
    }

    /// Linear radiance along one ray.
    fn shade(
        &self,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        near: &[(usize, Vector3<f64>, f64)],
        lamps: &[Lamp],
        cond: Condition,
        body_inv: Option<&Pose>,
    ) -> (Rgb, f64) {
        let night = cond == Condition::Night;
        let rain = cond == Condition::Rain;
        let sky = |d: &Vector3<f64>| -> Rgb {
            let up = d.z.max(0.0);
            if night {
                return mix([0.012, 0.012, 0.02], [0.002, 0.002, 0.006], up.sqrt());
            }
            let base = if rain {
                mix([0.62, 0.64, 0.66], [0.42, 0.44, 0.48], up)
            } else {
                mix([0.78, 0.84, 0.92], [0.32, 0.52, 0.85], up.sqrt())
            };
            // Clouds on a plane 400 m up.
            if d.z > 0.02 {
                let k = 400.0 / d.z;
                let cl = fbm(self.seed ^ 9, d.x * k, d.y * k, 120.0);
                let cover = if rain { 0.2 } else { 0.55 };
                let a = ((cl - cover) * 3.0).clamp(0.0, 1.0);
                return mix(base, [0.93, 0.93, 0.95], a * if rain { 0.5 } else { 0.8 });
            }
            base
        };
        let (albedo, emit, p, n, dist) = match self.trace(o, d, near) {
            Hit::Sky => return (sky(d), f64::INFINITY),
            Hit::Ground { p, dist } => {
                (self.ground_color(&p, dist), [0.0; 3], p, Vector3::z(), dist)
            }
            Hit::Object { i, p, n, dist } => {
                let (a, e) = self.object_color(&self.objects[i], &p, &n, night);
                (a, e, p, n, dist)
            }
        };
        let mut c = if night {
            let mut light = scale(albedo, 0.012);
            // Street lamps: a pool of warm light under each.
            for l in lamps {
                let v = l.p - p;
                let d2 = v.norm_squared();
                if d2 < 900.0 {
                    let cos = (v.dot(&n) / d2.sqrt()).max(0.0);
                    light = add(
                        light,
                        scale(mix(albedo, [1.0, 0.8, 0.5], 0.2), 2.5 * cos / (d2 + 2.0)),
                    );
                }
            }
            // Headlights: two cones forward from the body, fall-off with distance.
            if let Some(inv) = body_inv {
                let q = inv.rotation * p + inv.translation;
                if q.x > 0.5 {
                    let lateral = q.y.abs() / q.x;
                    let cone = (1.0 - (lateral / 0.45).powi(2)).max(0.0);
                    let down = if q.z < 1.2 { 1.0 } else { 0.3 };
                    let power = 60.0 * cone * down / (q.x * q.x + 4.0);
                    light = add(light, scale(albedo, power));
                }
                // Tail lights: a red glow on the road behind.
                if q.x < -0.5 && q.x > -12.0 && q.y.abs() < 4.0 && q.z < 0.5 {
                    let power = 2.0 / (q.x * q.x + 1.0);
                    light = add(
                        light,
                        [
                            albedo[0] * power,
                            albedo[1] * power * 0.1,
                            albedo[2] * power * 0.1,
                        ],
                    );
                }
            }
            add(light, emit)
        } else {
            let sun = n.dot(&self.sun).max(0.0);
            let k = if rain {
                0.55 + 0.25 * sun
            } else {
                0.45 + 0.7 * sun
            };
            scale(albedo, k)
        };
        // Haze with distance (also hides aliasing far away).
        let haze = (dist / if rain { FAR * 0.6 } else { FAR }).min(1.0).powi(2);
        c = mix(c, sky(&Vector3::new(d.x, d.y, 0.0).normalize()), haze);
        (c, dist)
    }
}

/// A rendered frame, RGB8, row-major.
pub struct Image {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width × height × 3` bytes.
    pub rgb: Vec<u8>,
}

/// The linear image and each pixel's hit distance along its ray (infinite for the sky).
fn render_linear(
    scene: &Scene,
    t_world_cam: &Pose,
    k: &Intrinsics,
    cond: Condition,
    fx: &FrameEffects,
) -> (Vec<Rgb>, Vec<f64>) {
    let body_inv = fx.body_pose.map(|b| b.inverse());
    let o = t_world_cam.translation;
    let fwd = t_world_cam.rotation * Vector3::z();
    let diag =
        ((k.width as f64 / 2.0 / k.fx).powi(2) + (k.height as f64 / 2.0 / k.fy).powi(2)).sqrt();
    let near = scene.visible(&o, &fwd, diag.atan());
    let lamps: Vec<Lamp> = if cond == Condition::Night {
        scene
            .lamps
            .iter()
            .filter(|l| (l.p - o).xy().norm() < 60.0)
            .copied()
            .collect()
    } else {
        Vec::new()
    };
    let (w, h) = (k.width as usize, k.height as usize);
    // Each object's rectangle on the image (from its corners), then per block of 8 × 8 pixels
    // the objects whose rectangle overlaps it: a ray is tested against those only.
    let inv = t_world_cam.inverse();
    let rects: Vec<[f64; 4]> = near
        .iter()
        .map(|&(i, _, _)| {
            let corners = scene.objects[i].corners();
            let mut r = [
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ];
            for c in corners {
                let q = inv.rotation * c + inv.translation;
                if q.z < 0.05 {
                    return [
                        f64::NEG_INFINITY,
                        f64::NEG_INFINITY,
                        f64::INFINITY,
                        f64::INFINITY,
                    ];
                }
                let (u, v) = (k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy);
                r = [r[0].min(u), r[1].min(v), r[2].max(u), r[3].max(v)];
            }
            [r[0] - 1.0, r[1] - 1.0, r[2] + 1.0, r[3] + 1.0]
        })
        .collect();
    const B: usize = 8;
    let (bw, bh) = (w.div_ceil(B), h.div_ceil(B));
    let mut blocks: Vec<Vec<(usize, Vector3<f64>, f64)>> = vec![Vec::new(); bw * bh];
    for (n, r) in near.iter().zip(&rects) {
        let bx0 = (r[0].max(0.0) / B as f64) as usize;
        let by0 = (r[1].max(0.0) / B as f64) as usize;
        let bx1 = ((r[2].min(w as f64 - 1.0)).max(0.0) / B as f64) as usize;
        let by1 = ((r[3].min(h as f64 - 1.0)).max(0.0) / B as f64) as usize;
        if r[2] < 0.0 || r[3] < 0.0 || r[0] > w as f64 || r[1] > h as f64 {
            continue;
        }
        for by in by0..=by1.min(bh - 1) {
            for bx in bx0..=bx1.min(bw - 1) {
                blocks[by * bw + bx].push(*n);
            }
        }
    }
    let mut out = Vec::with_capacity(w * h);
    let mut depth = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let ray_c = k.pixel_ray(u, v);
            let d = (t_world_cam.rotation * ray_c).normalize();
            let list = &blocks[(v / B) * bw + u / B];
            let (c, dist) = scene.shade(&o, &d, list, &lamps, cond, body_inv.as_ref());
            out.push(c);
            depth.push(dist);
        }
    }
    (out, depth)
}

/// Motion blur over the exposure: each pixel's world point (from its depth) is projected into
/// the camera a moment earlier, and the image is averaged along that displacement.
fn motion_blur(
    img: &[Rgb],
    depth: &[f64],
    t_world_cam: &Pose,
    earlier: &Pose,
    k: &Intrinsics,
) -> Vec<Rgb> {
    let (w, h) = (k.width as usize, k.height as usize);
    let inv = earlier.inverse();
    let mut out = img.to_vec();
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let ray_c = k.pixel_ray(u, v);
            let d = (t_world_cam.rotation * ray_c).normalize();
            let dist = if depth[i].is_finite() { depth[i] } else { 1e4 };
            let p = t_world_cam.translation + d * dist;
            let q = inv.rotation * p + inv.translation;
            if q.z <= 0.05 {
                continue;
            }
            let (du, dv) = (
                k.fx * q.x / q.z + k.cx - (u as f64 + 0.5),
                k.fy * q.y / q.z + k.cy - (v as f64 + 0.5),
            );
            let mut acc = img[i];
            let mut n = 1.0;
            for s in 1..=3 {
                let f = s as f64 / 3.0;
                let (x, y) = (u as f64 + 0.5 + du * f, v as f64 + 0.5 + dv * f);
                if x >= 0.0 && y >= 0.0 && (x as usize) < w && (y as usize) < h {
                    acc = add(acc, img[y as usize * w + x as usize]);
                    n += 1.0;
                }
            }
            out[i] = scale(acc, 1.0 / n);
        }
    }
    out
}

/// The mean of the `(2r+1)²` pixels around `(x, y)` (clipped at the borders).
fn blur_at(img: &[Rgb], w: usize, h: usize, x: usize, y: usize, r: usize) -> Rgb {
    let mut acc = [0.0; 3];
    let mut n = 0.0;
    for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
        for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
            acc = add(acc, img[yy * w + xx]);
            n += 1.0;
        }
    }
    scale(acc, 1.0 / n)
}

fn box_blur(img: &[Rgb], w: usize, h: usize, r: i64) -> Vec<Rgb> {
    let mut out = vec![[0.0; 3]; img.len()];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let mut acc = [0.0; 3];
            let mut n = 0.0;
            for dy in -r..=r {
                for dx in -r..=r {
                    let (xx, yy) = (x + dx, y + dy);
                    if xx >= 0 && yy >= 0 && xx < w as i64 && yy < h as i64 {
                        acc = add(acc, img[(yy as usize) * w + xx as usize]);
                        n += 1.0;
                    }
                }
            }
            out[(y as usize) * w + x as usize] = scale(acc, 1.0 / n);
        }
    }
    out
}

/// An approximately standard normal number from a hash (the sum of four uniforms, scaled).
fn gauss(h: u64) -> f64 {
    let x = hash(h);
    let u = |k: u32| ((x >> (k * 16)) & 0xffff) as f64 / 65536.0;
    (u(0) + u(1) + u(2) + u(3) - 2.0) * 3f64.sqrt()
}

/// `v^(1/2.2)` through a table (the exact power costs more than shading a pixel).
fn gamma(v: f64) -> f64 {
    use std::sync::OnceLock;
    static LUT: OnceLock<Vec<f32>> = OnceLock::new();
    let lut = LUT.get_or_init(|| {
        (0..=4096)
            .map(|i| ((i as f64 / 4096.0).powf(1.0 / 2.2)) as f32)
            .collect()
    });
    let x = v.clamp(0.0, 1.0) * 4096.0;
    let i = x as usize;
    if i >= 4096 {
        return 1.0;
    }
    let f = x - i as f64;
    lut[i] as f64 * (1.0 - f) + lut[i + 1] as f64 * f
}

/// Renders one frame of a camera at `t_world_cam` through `k` in `cond`.
pub fn render(
    scene: &Scene,
    t_world_cam: &Pose,
    k: &Intrinsics,
    cond: Condition,
    fx: &FrameEffects,
) -> Image {
    render_with_depth(scene, t_world_cam, k, cond, fx).0
}

/// [`render`], and each pixel's distance from the camera centre to what its ray (through the
/// pixel's centre) hits, metres, row-major (infinite for the sky): the geometry of the frame,
/// which the condition's effects (blur, rain, glare, noise) do not change.
pub fn render_with_depth(
    scene: &Scene,
    t_world_cam: &Pose,
    k: &Intrinsics,
    cond: Condition,
    fx: &FrameEffects,
) -> (Image, Vec<f64>) {
    let (w, h) = (k.width as usize, k.height as usize);
    let (mut img, depth) = render_linear(scene, t_world_cam, k, cond, fx);
    match cond {
        Condition::Night => {
            // Motion blur: the exposure spans from a moment earlier.
            if let Some(e) = &fx.earlier_pose {
                img = motion_blur(&img, &depth, t_world_cam, e, k);
            }
        }
        Condition::Rain => {
            img = box_blur(&img, w, h, 1);
            // Lower contrast.
            for p in img.iter_mut() {
                *p = mix(*p, [0.45, 0.46, 0.48], 0.25);
            }
            // Streaks: short bright slanted lines, different every frame.
            let n_streaks = (w * h) / 250;
            for s in 0..n_streaks as u64 {
                let hh = hash(fx.key ^ hash(s + 1));
                let (x0, y0) = (unit(hh) * w as f64, unit(hash(hh)) * h as f64);
                let len = 3.0 + 6.0 * unit(hash(hh ^ 1));
                for j in 0..len as usize {
                    let (x, y) = ((x0 + 0.3 * j as f64) as usize, (y0 + j as f64) as usize);
                    if x < w && y < h {
                        let p = &mut img[y * w + x];
                        *p = mix(*p, [0.85, 0.86, 0.9], 0.35);
                    }
                }
            }
            // Droplets on some lenses (fixed for the sequence): blurred discs.
            let lens = hash(fx.lens);
            if unit(lens) < 0.5 {
                let src = img.clone();
                let n = 1 + (unit(hash(lens)) * 4.0) as u64;
                for d in 0..n {
                    let hh = hash(lens ^ hash(d + 7));
                    let (cx, cy) = (unit(hh) * w as f64, unit(hash(hh)) * h as f64);
                    let r = (0.05 + 0.08 * unit(hash(hh ^ 3))) * w as f64;
                    let (y0, y1) = ((cy - r).max(0.0) as usize, ((cy + r) as usize + 1).min(h));
                    let (x0, x1) = ((cx - r).max(0.0) as usize, ((cx + r) as usize + 1).min(w));
                    for y in y0..y1 {
                        for x in x0..x1 {
                            let dd = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
                            if dd < r {
                                let a = 1.0 - (dd / r).powi(4);
                                let b = blur_at(&src, w, h, x, y, 3);
                                img[y * w + x] = mix(img[y * w + x], scale(b, 1.1), a);
                            }
                        }
                    }
                }
            }
        }
        Condition::Daylight => {}
    }
    // Glare / exposure burst: over-exposure and a bright bloom from a point in view.
    if fx.glare > 0.0 {
        let hh = hash(fx.key ^ 0x61a2e);
        let (gx, gy) = (unit(hh) * w as f64, unit(hash(hh)) * h as f64 * 0.6);
        let gain = 1.0 + 2.5 * fx.glare;
        for y in 0..h {
            for x in 0..w {
                let d2 =
                    ((x as f64 - gx).powi(2) + (y as f64 - gy).powi(2)) / (w as f64 * w as f64);
                let bloom = fx.glare * 1.5 / (1.0 + 40.0 * d2);
                let p = &mut img[y * w + x];
                *p = add(scale(*p, gain), [bloom, bloom * 0.95, bloom * 0.85]);
            }
        }
    }
    // Sensor: gamma, then noise (strong at night, slight by day), then 8 bits.
    let sigma = match cond {
        Condition::Night => 0.035,
        Condition::Rain => 0.008,
        Condition::Daylight => 0.004,
    };
    let mut rgb = Vec::with_capacity(w * h * 3);
    for (i, p) in img.iter().enumerate() {
        for (c, v) in p.iter().enumerate() {
            let g = gamma(*v);
            let shot = if cond == Condition::Night {
                (g * 0.02).sqrt()
            } else {
                0.0
            };
            let noise = (sigma + shot * 0.3)
                * gauss(fx.key ^ ((i * 3 + c) as u64 + 1).wrapping_mul(0x9E3779B97F4A7C15));
            rgb.push(((g + noise).clamp(0.0, 1.0) * 255.0 + 0.5) as u8);
        }
    }
    (
        Image {
            width: k.width,
            height: k.height,
            rgb,
        },
        depth,
    )
}

/// Encodes an image as PNG (fast compression; the bytes depend only on the pixels).
pub fn encode_png(img: &Image) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, img.width, img.height);
        e.set_color(png::ColorType::Rgb);
        e.set_depth(png::BitDepth::Eight);
        e.set_compression(png::Compression::Fast);
        let mut wr = e.write_header().expect("PNG header to memory");
        wr.write_image_data(&img.rgb).expect("PNG data to memory");
    }
    out
}

/// Pinhole intrinsics of a `width × height` image with horizontal field of view `hfov_deg`
/// (square pixels, principal point at the centre).
pub fn intrinsics(width: u32, height: u32, hfov_deg: f64) -> Intrinsics {
    let f = width as f64 / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
    Intrinsics {
        fx: f,
        fy: f,
        cx: width as f64 / 2.0,
        cy: height as f64 / 2.0,
        width,
        height,
    }
}

/// Image size of `aftvo synth --images`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageOptions {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

impl Default for ImageOptions {
    /// 160 × 90: nuScenes' aspect ratio, small enough to train a FlowNetS-style encoder on a CPU.
    fn default() -> Self {
        ImageOptions {
            width: 160,
            height: 90,
        }
    }
}

impl std::str::FromStr for ImageOptions {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (w, h) = s
            .split_once(['x', 'X'])
            .ok_or_else(|| format!("{s:?} is not WIDTHxHEIGHT, e.g. 160x90"))?;
        let p = |v: &str| -> Result<u32, String> {
            let n: u32 = v
                .trim()
                .parse()
                .map_err(|_| format!("{v:?} is not a number of pixels"))?;
            if !(16..=4096).contains(&n) {
                return Err(format!("{n} pixels is outside [16, 4096]"));
            }
            Ok(n)
        };
        Ok(ImageOptions {
            width: p(w)?,
            height: p(h)?,
        })
    }
}

impl std::fmt::Display for ImageOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

/// Decodes an 8-bit RGB PNG (as [`encode_png`] writes them).
pub fn decode_png(bytes: &[u8]) -> Result<Image, String> {
    let mut d = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .map_err(|e| e.to_string())?;
    let mut buf = vec![0; d.output_buffer_size().ok_or("PNG too large")?];
    let info = d.next_frame(&mut buf).map_err(|e| e.to_string())?;
    if info.color_type != png::ColorType::Rgb || info.bit_depth != png::BitDepth::Eight {
        return Err(format!(
            "expected 8-bit RGB, found {:?} {:?}",
            info.color_type, info.bit_depth
        ));
    }
    buf.truncate(info.buffer_size());
    Ok(Image {
        width: info.width,
        height: info.height,
        rgb: buf,
    })
}

/// Exposure time of a frame (night motion blur), µs.
const EXPOSURE_US: i64 = 20_000;

/// One frame to render: the camera, its frame number and time.
#[derive(Debug, Clone, Copy)]
pub struct FrameJob {
    /// Camera index in the rig.
    pub camera: usize,
    /// Frame number of the camera (its file name).
    pub index: usize,
    /// Time, µs.
    pub t: i64,
}

/// Every frame of every camera of a sequence, camera by camera.
pub fn frame_jobs(seq: &crate::sequence::Sequence) -> Vec<FrameJob> {
    seq.cameras
        .iter()
        .enumerate()
        .flat_map(|(camera, c)| {
            c.times
                .iter()
                .enumerate()
                .map(move |(index, &t)| FrameJob { camera, index, t })
        })
        .collect()
}

/// Renders one frame of a simulated sequence: the camera's pose from the ground truth and
/// `T_body_cam`, glare when the frame is inside one of the camera's failure bursts; with the
/// frame's per-pixel distances ([`render_with_depth`]).
pub fn render_frame(
    scene: &Scene,
    seq: &crate::sequence::Sequence,
    rig: &crate::rig::Rig,
    condition: Condition,
    seed: u64,
    size: ImageOptions,
    job: FrameJob,
) -> Option<(Image, Vec<f64>)> {
    let cam = &rig.cameras[job.camera];
    let k = intrinsics(size.width, size.height, cam.hfov_deg);
    let tbc = cam.t_body_cam();
    let body = seq.truth.pose_at(job.t as f64 / 1e6)?;
    let earlier = seq
        .truth
        .pose_at((job.t - EXPOSURE_US) as f64 / 1e6)
        .map(|b| b.compose(&tbc));
    let key = hash(seed ^ hash(((job.camera as u64) << 32) ^ job.index as u64 ^ 0xf7a3));
    let in_burst = seq.cameras[job.camera]
        .failures
        .iter()
        .any(|&(a, b)| (a..=b).contains(&job.t));
    let fx = FrameEffects {
        earlier_pose: earlier,
        body_pose: Some(body),
        glare: if in_burst {
            0.6 + 0.4 * unit(hash(key))
        } else {
            0.0
        },
        key,
        lens: hash(seed ^ ((job.camera as u64 + 1) * 0x51ed)),
    };
    Some(render_with_depth(
        scene,
        &body.compose(&tbc),
        &k,
        condition,
        &fx,
    ))
}

/// A frame's per-pixel distances as `aftvo synth --depth` writes them: little-endian f32,
/// row-major, `+inf` for the sky.
pub fn encode_depth(depth: &[f64]) -> Vec<u8> {
    depth
        .iter()
        .flat_map(|&d| (d as f32).to_le_bytes())
        .collect()
}

/// Tiles images into one (rows of equal-size images, 2-pixel dark gaps).
pub fn contact_sheet(rows: &[Vec<Image>]) -> Image {
    let (w, h) = rows
        .iter()
        .flatten()
        .next()
        .map_or((1, 1), |i| (i.width as usize, i.height as usize));
    let cols = rows.iter().map(Vec::len).max().unwrap_or(1).max(1);
    let gap = 2;
    let (sw, sh) = (cols * (w + gap) + gap, rows.len().max(1) * (h + gap) + gap);
    let mut rgb = vec![24u8; sw * sh * 3];
    for (r, row) in rows.iter().enumerate() {
        for (c, img) in row.iter().enumerate() {
            let (x0, y0) = (gap + c * (w + gap), gap + r * (h + gap));
            for y in 0..h.min(img.height as usize) {
                for x in 0..w.min(img.width as usize) {
                    let src = (y * img.width as usize + x) * 3;
                    let dst = ((y0 + y) * sw + x0 + x) * 3;
                    rgb[dst..dst + 3].copy_from_slice(&img.rgb[src..src + 3]);
                }
            }
        }
    }
    Image {
        width: sw as u32,
        height: sh as u32,
        rgb,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    /// A camera at height 1.5 m looking along world x (camera z = world x, camera x = −world y,
    /// camera y = −world z).
    fn forward_camera(x: f64) -> Pose {
        Pose::new(
            Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0),
            Vector3::new(x, 0.0, 1.5),
        )
    }

    #[test]
    fn a_marker_lands_where_the_pinhole_model_says() {
        let k = intrinsics(160, 90, 70.0);
        let cam = forward_camera(0.0);
        for (i, at) in [
            Vector3::new(12.0, 2.0, 2.5),
            Vector3::new(20.0, -4.0, 0.6),
            Vector3::new(8.0, 0.5, 1.0),
        ]
        .into_iter()
        .enumerate()
        {
            let mut scene = Scene::empty(1, 0.0);
            scene.add_marker(at, 0.12, [1.0, 0.0, 0.0]);
            let img = render(
                &scene,
                &cam,
                &k,
                Condition::Daylight,
                &FrameEffects::default(),
            );
            let inv = cam.inverse();
            let (u, v) = k.project(&(inv.rotation * at + inv.translation)).unwrap();
            // The red pixels' centroid.
            let (mut su, mut sv, mut n) = (0.0, 0.0, 0.0);
            for y in 0..90 {
                for x in 0..160 {
                    let p = &img.rgb[(y * 160 + x) * 3..][..3];
                    if p[0] > 120 && p[1] < 60 && p[2] < 60 {
                        su += x as f64 + 0.5;
                        sv += y as f64 + 0.5;
                        n += 1.0;
                    }
                }
            }
            assert!(n > 0.0, "marker {i} not visible");
            let (cu, cv) = (su / n, sv / n);
            assert!(
                (cu - u).abs() < 1.0 && (cv - v).abs() < 1.0,
                "marker {i}: rendered at ({cu:.2}, {cv:.2}), projected ({u:.2}, {v:.2})"
            );
        }
    }

    #[test]
    fn depth_is_the_distance_along_each_pixels_ray() {
        let k = intrinsics(80, 45, 70.0);
        let cam = forward_camera(0.0);
        let (img, depth) = render_with_depth(
            &Scene::empty(2, 0.0),
            &cam,
            &k,
            Condition::Night,
            &FrameEffects {
                earlier_pose: Some(forward_camera(-0.2)),
                ..Default::default()
            },
        );
        assert_eq!(depth.len(), 80 * 45);
        assert_eq!(img.rgb.len(), 80 * 45 * 3);
        for v in 0..45 {
            for u in 0..80 {
                let dy = (v as f64 + 0.5 - k.cy) / k.fy;
                let dx = (u as f64 + 0.5 - k.cx) / k.fx;
                let d = depth[v * 80 + u];
                if dy > 0.0 {
                    // The flat ground 1.5 m below: the ray (dx, dy, 1) reaches it at 1.5 / dy.
                    let want = 1.5 / dy * (1.0 + dx * dx + dy * dy).sqrt();
                    assert!(
                        (d - want).abs() < 1e-6 * want,
                        "pixel ({u}, {v}): {d} m, expected {want}"
                    );
                } else {
                    assert!(d.is_infinite(), "pixel ({u}, {v}) above the horizon: {d}");
                }
            }
        }
        let bytes = encode_depth(&depth);
        assert_eq!(bytes.len(), 80 * 45 * 4);
        let last = f32::from_le_bytes(bytes[bytes.len() - 4..].try_into().unwrap());
        assert_eq!(last, depth[80 * 45 - 1] as f32);
    }

    #[test]
    fn the_horizon_and_the_ground_are_where_they_should_be() {
        let k = intrinsics(160, 90, 70.0);
        let img = render(
            &Scene::empty(2, 0.0),
            &forward_camera(0.0),
            &k,
            Condition::Daylight,
            &FrameEffects::default(),
        );
        // Sky (blue-ish) above the principal row, ground (green) below.
        let px = |x: usize, y: usize| &img.rgb[(y * 160 + x) * 3..][..3];
        assert!(px(80, 10)[2] > px(80, 10)[1], "sky at the top");
        assert!(px(80, 80)[1] > px(80, 80)[2], "grass at the bottom");
    }
}

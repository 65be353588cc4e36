//! The synthetic driving world: a straight road along +z with lane markings, curbs,
//! sidewalks, building facades, parked cars, poles and trees, and a sky at infinity.
//!
//! World frame = camera convention: x right, y down, z forward; the road surface is y = 0.
//! Everything is static, so that view synthesis between frames is exact.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::texture::{Rgb, fbm, hash3, hsv, mix, scale, value_noise};

/// Half width of the road (curb faces at x = +-ROAD_HALF).
pub const ROAD_HALF: f32 = 5.0;
/// Height of curb and sidewalk above the road.
pub const CURB_HEIGHT: f32 = 0.15;
/// Width of the curb's top before the sidewalk paving starts.
const CURB_WIDTH: f32 = 0.3;
/// Length of one acceleration cell along z.
const CELL: f32 = 8.0;
/// Rays that hit nothing closer than this see the sky.
pub const FAR: f32 = 400.0;
/// Objects stand within |x| < MAX_X and below y = -MAX_HEIGHT (buildings are at most 22 m).
const MAX_X: f32 = 25.0;
const MAX_HEIGHT: f32 = 23.0;

#[derive(Clone, Debug)]
pub enum Material {
    Facade { base: Rgb, trim: Rgb, window_w: f32, window_h: f32, seed: u32 },
    CarBody { color: Rgb, seed: u32 },
    Glass { seed: u32 },
    Tyre,
    Pole { seed: u32 },
    Bark { seed: u32 },
    Foliage { base: Rgb, seed: u32 },
}

#[derive(Clone, Debug)]
enum Shape {
    Box { min: [f32; 3], max: [f32; 3] },
    Sphere { c: [f32; 3], r: f32 },
}

#[derive(Clone, Debug)]
struct Object {
    shape: Shape,
    material: Material,
}

/// A ray-surface intersection.
pub struct Hit {
    /// Ray parameter (with an unnormalised direction).
    pub t: f32,
    pub color: Rgb,
    /// Lidar reflectance in [0, 1].
    pub reflectance: f32,
}

pub struct World {
    objects: Vec<Object>,
    /// Object indices per z cell, starting at `z0`.
    cells: Vec<Vec<usize>>,
    z0: f32,
    seed: u32,
    /// Light direction (towards the sun), unit.
    light: [f32; 3],
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn normalize(a: [f32; 3]) -> [f32; 3] {
    let n = dot(a, a).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

/// A row of building boxes on one side of the road, with varied set-backs, heights and gaps.
fn buildings(rng: &mut ChaCha8Rng, side: f32, lo: f32, hi: f32, objects: &mut Vec<Object>) {
    let mut z = lo;
    while z < hi {
        let len = rng.random_range(8.0..26.0);
        if rng.random_bool(0.18) {
            z += rng.random_range(3.0..7.0);
            continue;
        }
        let front = ROAD_HALF + 3.0 + rng.random_range(0.0..3.5);
        let height = rng.random_range(5.0..22.0);
        let (x0, x1) = if side > 0.0 { (front, front + 12.0) } else { (-front - 12.0, -front) };
        let base = hsv(rng.random_range(0.0..1.0), rng.random_range(0.1..0.55), rng.random_range(0.35..0.85));
        let trim = hsv(rng.random_range(0.0..1.0), rng.random_range(0.0..0.3), rng.random_range(0.2..0.9));
        objects.push(Object {
            shape: Shape::Box { min: [x0, -height, z], max: [x1, 0.0, z + len] },
            material: Material::Facade {
                base,
                trim,
                window_w: rng.random_range(1.4..3.0),
                window_h: rng.random_range(2.6..3.4),
                seed: rng.random(),
            },
        });
        z += len;
    }
}

/// Parked cars along one curb: body, glass cabin, four tyres.
fn parked_cars(rng: &mut ChaCha8Rng, side: f32, lo: f32, hi: f32, objects: &mut Vec<Object>) {
    let mut z = lo + rng.random_range(0.0..10.0);
    while z < hi {
        let (len, wid, hgt) = (rng.random_range(3.8..4.8), rng.random_range(1.7..1.9), rng.random_range(1.35..1.6));
        let xc = side * (ROAD_HALF - 1.0);
        let color = hsv(rng.random_range(0.0..1.0), rng.random_range(0.2..0.9), rng.random_range(0.25..0.95));
        let seed: u32 = rng.random();
        let (x0, x1) = (xc - wid / 2.0, xc + wid / 2.0);
        objects.push(Object {
            shape: Shape::Box { min: [x0, -0.95, z], max: [x1, -0.3, z + len] },
            material: Material::CarBody { color, seed },
        });
        let cab = len * rng.random_range(0.45..0.6);
        let cz = z + (len - cab) * rng.random_range(0.3..0.6);
        objects.push(Object {
            shape: Shape::Box { min: [x0 + 0.1, -hgt, cz], max: [x1 - 0.1, -0.95, cz + cab] },
            material: Material::Glass { seed },
        });
        for (wz0, wz1) in [(z + 0.4, z + 1.1), (z + len - 1.1, z + len - 0.4)] {
            objects.push(Object {
                shape: Shape::Box { min: [x0 + 0.05, -0.32, wz0], max: [x1 - 0.05, 0.0, wz1] },
                material: Material::Tyre,
            });
        }
        z += len + rng.random_range(1.5..14.0);
    }
}

/// Poles and trees on one sidewalk.
fn poles_and_trees(rng: &mut ChaCha8Rng, side: f32, lo: f32, hi: f32, objects: &mut Vec<Object>) {
    let mut z = lo + rng.random_range(0.0..8.0);
    while z < hi {
        if rng.random_bool(0.5) {
            let x = side * (ROAD_HALF + 0.6);
            let h = rng.random_range(4.5..7.5);
            objects.push(Object {
                shape: Shape::Box { min: [x - 0.08, -h, z - 0.08], max: [x + 0.08, -CURB_HEIGHT, z + 0.08] },
                material: Material::Pole { seed: rng.random() },
            });
        } else {
            let x = side * (ROAD_HALF + rng.random_range(1.2..2.2));
            let trunk = rng.random_range(2.0..3.2);
            let r = rng.random_range(1.1..2.0);
            objects.push(Object {
                shape: Shape::Box { min: [x - 0.15, -trunk, z - 0.15], max: [x + 0.15, -CURB_HEIGHT, z + 0.15] },
                material: Material::Bark { seed: rng.random() },
            });
            let base = hsv(rng.random_range(0.2..0.38), rng.random_range(0.4..0.8), rng.random_range(0.25..0.55));
            objects.push(Object {
                shape: Shape::Sphere { c: [x, -trunk - r * 0.8, z], r },
                material: Material::Foliage { base, seed: rng.random() },
            });
        }
        z += rng.random_range(9.0..24.0);
    }
}

/// The objects overlapping each `CELL`-long slice of `z` in `[lo, hi]` (the ray walk's index).
fn cell_index(objects: &[Object], lo: f32, hi: f32) -> Vec<Vec<usize>> {
    let ncells = ((hi - lo) / CELL).ceil() as usize + 2;
    let mut cells = vec![Vec::new(); ncells];
    for (i, o) in objects.iter().enumerate() {
        let (za, zb) = match &o.shape {
            Shape::Box { min, max } => (min[2], max[2]),
            Shape::Sphere { c, r } => (c[2] - r, c[2] + r),
        };
        let a = (((za - lo) / CELL).floor().max(0.0) as usize).min(ncells - 1);
        let b = (((zb - lo) / CELL).floor().max(0.0) as usize).min(ncells - 1);
        for cell in &mut cells[a..=b] {
            cell.push(i);
        }
    }
    cells
}

/// The nearest surface found so far along a ray (`t` starts at the far limit).
struct Nearest {
    t: f32,
    hit: Option<(f32, Surface)>,
}

impl Nearest {
    fn consider(&mut self, t: f32, s: Surface) {
        if t > 1e-4 && t < self.t {
            self.t = t;
            self.hit = Some((t, s));
        }
    }
}

/// Road (y = 0, |x| < ROAD_HALF), sidewalk and curb tops (y = -CURB_HEIGHT), curb faces.
fn ground_hits(o: [f32; 3], d: [f32; 3], near: &mut Nearest) {
    if d[1].abs() > 1e-9 {
        let t = (0.0 - o[1]) / d[1];
        let x = o[0] + t * d[0];
        if x.abs() < ROAD_HALF {
            near.consider(t, Surface::Road);
        }
        let t = (-CURB_HEIGHT - o[1]) / d[1];
        let x = o[0] + t * d[0];
        if x.abs() >= ROAD_HALF {
            near.consider(t, if x.abs() < ROAD_HALF + CURB_WIDTH { Surface::Curb } else { Surface::Sidewalk });
        }
    }
    if d[0].abs() > 1e-9 {
        for side in [-1.0f32, 1.0] {
            let t = (side * ROAD_HALF - o[0]) / d[0];
            let y = o[1] + t * d[1];
            if (-CURB_HEIGHT..=0.0).contains(&y) {
                near.consider(t, Surface::CurbFace);
            }
        }
    }
}

impl World {
    /// Builds the world of one drive covering `z` in `[z_start, z_end]` (plus margins).
    pub fn generate(seed: u64, z_start: f32, z_end: f32) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut objects = Vec::new();
        let (lo, hi) = (z_start - 30.0, z_end + FAR * 0.5);
        for side in [-1.0f32, 1.0] {
            buildings(&mut rng, side, lo, hi, &mut objects);
            parked_cars(&mut rng, side, lo, hi, &mut objects);
            poles_and_trees(&mut rng, side, lo, hi, &mut objects);
        }
        let cells = cell_index(&objects, lo, hi);
        Self { objects, cells, z0: lo, seed: seed as u32, light: normalize([0.45, -1.0, -0.35]) }
    }

    /// The closest surface along `o + t d` (`d` need not be unit; `d.z > 0` is assumed for
    /// the cell walk, rays with `d.z <= 0` test every object), or `None` for the sky.
    ///
    /// `pixel_angle` is the angle one pixel subtends (1 / focal length): with the distance
    /// and the incidence angle it gives the pixel's footprint on the surface, which
    /// band-limits the textures.
    pub fn trace(&self, o: [f32; 3], d: [f32; 3], pixel_angle: f32) -> Option<Hit> {
        // Every object lies in the slab |x| < MAX_X, -MAX_HEIGHT < y <= 0: the cell walk
        // stops where the ray leaves it (this keeps sky and side rays cheap).
        let mut near = Nearest { t: FAR / dot(d, d).sqrt(), hit: None };
        let mut slab = near.t;
        if d[1] < 0.0 {
            slab = slab.min((-MAX_HEIGHT - o[1]) / d[1]);
        }
        if d[0].abs() > 1e-9 {
            slab = slab.min((MAX_X * d[0].signum() - o[0]) / d[0]);
        }
        ground_hits(o, d, &mut near);
        self.object_hits(o, d, slab, &mut near);
        let (t, surface) = near.hit?;
        let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
        let normal = self.normal(&surface, p);
        let dn = dot(d, d).sqrt();
        let cos = (dot(normal, d) / dn).abs().max(0.15);
        let footprint = t * dn * pixel_angle / cos;
        let color = self.shade(&surface, p, footprint);
        let lambert = dot(normal, self.light).max(0.0);
        let mut c = scale(color, 0.45 + 0.6 * lambert);
        let dist = t * dot(d, d).sqrt();
        c = mix(c, self.horizon(), 1.0 - (-dist / 350.0).exp());
        let reflectance = crate::data::augment::luma(color[0], color[1], color[2]).clamp(0.0, 1.0);
        Some(Hit { t, color: c, reflectance })
    }

    /// The objects along the ray: walk the z cells from the origin in the ray's z direction
    /// until the nearest hit (or the slab exit at `slab`) lies inside the cell just tested.
    fn object_hits(&self, o: [f32; 3], d: [f32; 3], slab: f32, near: &mut Nearest) {
        let mut cell = ((o[2] - self.z0) / CELL).floor().clamp(0.0, (self.cells.len() - 1) as f32) as usize;
        loop {
            for &i in &self.cells[cell] {
                if let Some((t, n)) = intersect(&self.objects[i].shape, o, d) {
                    near.consider(t, Surface::Object(i, n));
                }
            }
            let z_end = o[2] + near.t.min(slab) * d[2];
            if d[2] >= 0.0 {
                if z_end <= self.z0 + (cell + 1) as f32 * CELL || cell + 1 == self.cells.len() {
                    break;
                }
                cell += 1;
            } else {
                if z_end >= self.z0 + cell as f32 * CELL || cell == 0 {
                    break;
                }
                cell -= 1;
            }
        }
    }

    fn horizon(&self) -> Rgb {
        [0.78, 0.83, 0.88]
    }

    /// The sky seen along direction `d` (no parallax: it is at infinity).
    pub fn sky(&self, d: [f32; 3]) -> Rgb {
        let d = normalize(d);
        let elev = (-d[1]).clamp(-1.0, 1.0).asin();
        let azim = d[0].atan2(d[2]);
        let zenith = [0.32, 0.5, 0.82];
        let base = mix(self.horizon(), zenith, (elev / 0.6).clamp(0.0, 1.0));
        let cloud = fbm(azim * 6.0, elev * 14.0, 5, self.seed ^ 0x51c0, 0.0);
        let cover = ((cloud - 0.5) * 3.0).clamp(0.0, 1.0);
        mix(base, [0.95, 0.95, 0.96], cover * 0.85)
    }

    fn normal(&self, s: &Surface, p: [f32; 3]) -> [f32; 3] {
        match s {
            Surface::Road | Surface::Curb | Surface::Sidewalk => [0.0, -1.0, 0.0],
            Surface::CurbFace => [-p[0].signum(), 0.0, 0.0],
            Surface::Object(_, n) => *n,
        }
    }

    /// The albedo at `p`; `fp` is the pixel footprint in metres.
    fn shade(&self, s: &Surface, p: [f32; 3], fp: f32) -> Rgb {
        let seed = self.seed;
        match s {
            Surface::Road => {
                let n = fbm(p[0] * 3.0, p[2] * 3.0, 5, seed ^ 11, fp * 3.0);
                let patches = value_noise(p[0] * 0.3, p[2] * 0.3, seed ^ 12);
                let g = 0.2 + 0.24 * n + 0.08 * patches;
                let mut c = [g, g, g * 1.03];
                // Lane markings: dashed centre line, solid edge lines.
                let dash = (p[2] / 9.0).rem_euclid(1.0) < 0.35;
                let centre = if dash { line(p[0], 0.16, fp) } else { 0.0 };
                let edge = line(p[0].abs() - (ROAD_HALF - 0.35), 0.16, fp);
                let paint = centre.max(edge);
                if paint > 0.0 {
                    let m = 0.75 + 0.15 * n;
                    c = mix(c, [m, m, m * 0.95], paint);
                }
                c
            }
            Surface::Curb | Surface::CurbFace => {
                let n = fbm(p[0] * 4.0 + p[1] * 4.0, p[2] * 4.0, 4, seed ^ 21, fp * 4.0);
                let seg = hash3((p[2] / 1.0).floor() as i32, 0, seed ^ 22);
                let g = 0.55 + 0.2 * n + 0.1 * seg;
                [g, g * 0.98, g * 0.95]
            }
            Surface::Sidewalk => {
                let (u, v) = (p[0] / 0.6, p[2] / 0.6);
                let tile = hash3(u.floor() as i32, v.floor() as i32, seed ^ 31);
                let grout = line(u - u.round(), 0.06, fp / 0.6).max(line(v - v.round(), 0.06, fp / 0.6));
                let n = fbm(p[0] * 4.0, p[2] * 4.0, 4, seed ^ 32, fp * 4.0);
                let g = 0.3 * grout + (1.0 - grout) * (0.5 + 0.15 * tile + 0.15 * n);
                [g * 1.02, g, g * 0.94]
            }
            Surface::Object(i, normal) => self.material_color(&self.objects[*i].material, p, *normal, fp),
        }
    }

    fn material_color(&self, m: &Material, p: [f32; 3], n: [f32; 3], fp: f32) -> Rgb {
        // Face coordinates: horizontal along the face, vertical = -y.
        let u = if n[0].abs() > 0.5 { p[2] } else { p[0] };
        let v = -p[1];
        match m {
            Material::Facade { base, trim, window_w, window_h, seed } => {
                let brick = fbm(u * 2.0, v * 2.0, 5, *seed, fp * 2.0);
                let (cu, cv) = (u / window_w, v / window_h);
                let (fu, fv) = (cu.rem_euclid(1.0), cv.rem_euclid(1.0));
                let in_window = (0.2..0.8).contains(&fu) && (0.25..0.8).contains(&fv) && v > 0.8;
                if in_window {
                    let refl = value_noise(cu * 3.0, cv * 3.0, seed ^ 7);
                    let lit = hash3(cu.floor() as i32, cv.floor() as i32, *seed);
                    let glass = [0.12 + 0.25 * refl, 0.15 + 0.25 * refl, 0.2 + 0.3 * refl];
                    mix(glass, [0.9, 0.8, 0.5], if lit > 0.85 { 0.6 } else { 0.0 })
                } else if ((0.12..0.2).contains(&fu) || (0.8..0.88).contains(&fu)) && v > 0.8 {
                    scale(*trim, 0.8 + 0.3 * brick)
                } else {
                    let course = line((v * 4.0) - (v * 4.0).round(), 0.1, fp * 4.0);
                    scale(*base, (0.7 + 0.5 * brick) * (1.0 - 0.2 * course))
                }
            }
            Material::CarBody { color, seed } => {
                let n2 = fbm(u * 2.0, v * 2.0, 4, *seed, fp * 2.0);
                let stripe = line(v - 0.62, 0.08, fp);
                scale(*color, (0.75 + 0.4 * n2) * (1.0 - 0.5 * stripe))
            }
            Material::Glass { seed } => {
                let r = value_noise(u * 2.0, v * 6.0, *seed);
                [0.1 + 0.3 * r, 0.12 + 0.3 * r, 0.16 + 0.35 * r]
            }
            Material::Tyre => {
                let g = 0.06 + 0.06 * value_noise(u * 10.0, v * 10.0, 3);
                [g, g, g]
            }
            Material::Pole { seed } => {
                let g = 0.45 + 0.25 * fbm(u * 4.0, v * 2.0, 3, *seed, fp * 4.0);
                [g, g, g * 1.05]
            }
            Material::Bark { seed } => {
                let b = fbm(u * 6.0, v * 2.0, 4, *seed, fp * 6.0);
                [0.25 + 0.2 * b, 0.17 + 0.12 * b, 0.1 + 0.06 * b]
            }
            Material::Foliage { base, seed } => {
                let a = fbm(p[0] * 2.0 + p[1] * 1.5, p[2] * 2.0 - p[1] * 1.5, 6, *seed, fp * 2.0);
                scale(*base, 0.45 + 1.0 * a)
            }
        }
    }
}

/// Coverage in [0, 1] of a pixel of size `fp` centred at signed distance `d` from the middle
/// of a line of width `width` (a box-filtered line: thin lines fade instead of aliasing).
fn line(d: f32, width: f32, fp: f32) -> f32 {
    let fp = fp.max(1e-6);
    let lo = (d.abs() - 0.5 * fp).max(-0.5 * width);
    let hi = (d.abs() + 0.5 * fp).min(0.5 * width);
    ((hi - lo).max(0.0) / fp).min(1.0)
}

enum Surface {
    Road,
    Curb,
    CurbFace,
    Sidewalk,
    Object(usize, [f32; 3]),
}

/// Ray-shape intersection: the nearest positive `t` and the outward normal.
fn intersect(shape: &Shape, o: [f32; 3], d: [f32; 3]) -> Option<(f32, [f32; 3])> {
    match shape {
        Shape::Box { min, max } => {
            let (mut t0, mut t1) = (f32::NEG_INFINITY, f32::INFINITY);
            let mut axis = 0;
            let mut sign = 1.0;
            for a in 0..3 {
                if d[a].abs() < 1e-12 {
                    if o[a] < min[a] || o[a] > max[a] {
                        return None;
                    }
                    continue;
                }
                let inv = 1.0 / d[a];
                let (mut ta, mut tb) = ((min[a] - o[a]) * inv, (max[a] - o[a]) * inv);
                let mut s = -1.0;
                if ta > tb {
                    std::mem::swap(&mut ta, &mut tb);
                    s = 1.0;
                }
                if ta > t0 {
                    t0 = ta;
                    axis = a;
                    sign = s;
                }
                t1 = t1.min(tb);
            }
            if t0 > t1 || t0 <= 1e-4 {
                return None;
            }
            let mut n = [0.0; 3];
            n[axis] = sign;
            Some((t0, n))
        }
        Shape::Sphere { c, r } => {
            let oc = [o[0] - c[0], o[1] - c[1], o[2] - c[2]];
            let a = dot(d, d);
            let b = dot(oc, d);
            let cc = dot(oc, oc) - r * r;
            let disc = b * b - a * cc;
            if disc < 0.0 {
                return None;
            }
            let t = (-b - disc.sqrt()) / a;
            if t <= 1e-4 {
                return None;
            }
            let p = [o[0] + t * d[0] - c[0], o[1] + t * d[1] - c[1], o[2] + t * d[2] - c[2]];
            Some((t, [p[0] / r, p[1] / r, p[2] / r]))
        }
    }
}

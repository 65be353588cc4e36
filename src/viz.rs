//! Visualisation: matplotlib's magma colour map (as Monodepth2's `test_simple.py` uses it),
//! disparity and depth pictures, image montages and the loss plot.

use crate::map::Map;

/// A `(step, loss)` curve.
pub type Curve = Vec<(usize, f64)>;

/// Maps `t` in [0, 1] to magma as matplotlib does (`cmap(t)`: index `floor(t * 256)`, 1.0
/// to the last entry, out-of-range values clipped), then `* 255` truncated to `u8` as
/// Monodepth2 writes its PNGs.
pub fn magma(t: f32) -> [u8; 3] {
    let i = if t.is_nan() { 0 } else { ((t * 256.0) as i64).clamp(0, 255) as usize };
    MAGMA[i]
}

/// An RGB canvas (`h * w * 3` bytes) for montages.
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

impl Canvas {
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height, rgb: vec![0; width * height * 3] }
    }

    /// Copies an interleaved RGB image of size `w x h` with its top-left corner at `(x0, y0)`.
    pub fn paste(&mut self, x0: usize, y0: usize, w: usize, h: usize, rgb: &[u8]) {
        for y in 0..h.min(self.height.saturating_sub(y0)) {
            let n = w.min(self.width.saturating_sub(x0)) * 3;
            let dst = ((y0 + y) * self.width + x0) * 3;
            self.rgb[dst..dst + n].copy_from_slice(&rgb[y * w * 3..y * w * 3 + n]);
        }
    }

    pub fn fill(&mut self, color: [u8; 3]) {
        self.rgb.chunks_mut(3).for_each(|p| p.copy_from_slice(&color));
    }

    pub fn set(&mut self, x: i64, y: i64, color: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&color);
        }
    }

    /// A line from `(x0, y0)` to `(x1, y1)` (Bresenham), `thick` pixels wide.
    pub fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), color: [u8; 3], thick: i64) {
        let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as i64).max(1);
        for i in 0..=steps {
            let t = i as f64 / steps as f64;
            let (x, y) = ((x0 + (x1 - x0) * t).round() as i64, (y0 + (y1 - y0) * t).round() as i64);
            for dy in 0..thick {
                for dx in 0..thick {
                    self.set(x + dx - thick / 2, y + dy - thick / 2, color);
                }
            }
        }
    }
}

/// Loss curves as a PNG: training loss per logged step (blue line) and validation loss per
/// epoch (orange dots) on a log scale, with a grid line per decade (grey) and at 2x and 5x
/// (light). No text: the numbers are in the log.
pub fn plot_losses(train: &Curve, val: &Curve, png: &std::path::Path) -> anyhow::Result<()> {
    let (w, h, m) = (800usize, 400usize, 30f64);
    let mut c = Canvas::new(w, h);
    c.fill([255, 255, 255]);
    let all: Vec<(usize, f64)> =
        train.iter().chain(val.iter()).copied().filter(|(_, l)| *l > 0.0 && l.is_finite()).collect();
    if !all.is_empty() {
        let max_step = all.iter().map(|p| p.0).max().unwrap_or(1).max(1) as f64;
        let (lo, hi) =
            all.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1.log10()), b.max(p.1.log10())));
        let (lo, hi) = if hi - lo < 1e-3 { (lo - 0.5, hi + 0.5) } else { (lo, hi) };
        let x = |s: usize| m + (s as f64 / max_step) * (w as f64 - 2.0 * m);
        let y = |l: f64| (h as f64 - m) - (l.log10() - lo) / (hi - lo) * (h as f64 - 2.0 * m);
        for d in (lo.floor() as i64)..=(hi.ceil() as i64) {
            let yy = y(10f64.powi(d as i32));
            if yy >= m - 1.0 && yy <= h as f64 - m + 1.0 {
                c.line((m, yy), (w as f64 - m, yy), [200, 200, 200], 1);
            }
            // Minor lines at 2x and 5x.
            for k in [2.0, 5.0] {
                let yy = y(k * 10f64.powi(d as i32));
                if yy >= m && yy <= h as f64 - m {
                    c.line((m, yy), (w as f64 - m, yy), [235, 235, 235], 1);
                }
            }
        }
        c.line((m, h as f64 - m), (w as f64 - m, h as f64 - m), [0, 0, 0], 1);
        c.line((m, m), (m, h as f64 - m), [0, 0, 0], 1);
        let pts: Vec<(f64, f64)> = train.iter().filter(|p| p.1 > 0.0).map(|&(s, l)| (x(s), y(l))).collect();
        for p in pts.windows(2) {
            c.line(p[0], p[1], [31, 119, 180], 2);
        }
        for &(s, l) in val.iter().filter(|p| p.1 > 0.0) {
            c.line((x(s) - 3.0, y(l)), (x(s) + 3.0, y(l)), [255, 127, 14], 6);
        }
    }
    crate::io::save_rgb_png(png, w, h, &c.rgb)
}

/// A planar `[3, H, W]` image in [0, 1] (`hw` = H * W pixels) as interleaved 8-bit RGB
/// (values outside [0, 1] saturate).
pub fn planar_to_rgb8(planar: &[f32], hw: usize) -> Vec<u8> {
    (0..hw).flat_map(|p| [0, 1, 2].map(|c| (planar[c * hw + p] * 255.0) as u8)).collect()
}

/// A depth map (metres, 0 = none) as magma on inverse depth (near = bright), none = black.
pub fn depth_to_rgb(depth: &[f32], max_depth: f32) -> Vec<u8> {
    let min_inv = 1.0 / max_depth;
    let max_inv = depth.iter().filter(|&&d| d > 0.0).map(|&d| 1.0 / d).fold(min_inv, f32::max);
    depth
        .iter()
        .flat_map(|&d| if d > 0.0 { magma((1.0 / d - min_inv) / (max_inv - min_inv).max(1e-6)) } else { [0, 0, 0] })
        .collect()
}

/// NumPy's default (linear) percentile of `values`, `q` in [0, 100].
pub fn percentile(values: &[f32], q: f64) -> f32 {
    let mut v: Vec<f32> = values.to_vec();
    v.sort_by(f32::total_cmp);
    if v.is_empty() {
        return f32::NAN;
    }
    let pos = q / 100.0 * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let t = pos - lo as f64;
    (v[lo] as f64 * (1.0 - t) + v[hi] as f64 * t) as f32
}

/// `test_simple.py`'s colouring of a disparity: magma over [min, 95th percentile] (values
/// above clip), interleaved RGB.
pub fn colorize(disp: &Map) -> Vec<u8> {
    let vmin = disp.data.iter().copied().fold(f32::INFINITY, f32::min);
    let vmax = percentile(&disp.data, 95.0);
    let span = vmax - vmin;
    disp.data.iter().flat_map(|&d| magma(if span > 0.0 { (d - vmin) / span } else { 0.0 })).collect()
}

/// matplotlib 3.11's `magma` colour table, `(colors * 255).astype(uint8)`.
#[rustfmt::skip]
const MAGMA: [[u8; 3]; 256] = [
    [0, 0, 3], [0, 0, 4], [0, 0, 6], [1, 0, 7], [1, 1, 9], [1, 1, 11], [2, 2, 13], [2, 2, 15],
    [3, 3, 17], [4, 3, 19], [4, 4, 21], [5, 4, 23], [6, 5, 25], [7, 5, 27], [8, 6, 29], [9, 7, 31],
    [10, 7, 34], [11, 8, 36], [12, 9, 38], [13, 10, 40], [14, 10, 42], [15, 11, 44], [16, 12, 47], [17, 12, 49],
    [18, 13, 51], [20, 13, 53], [21, 14, 56], [22, 14, 58], [23, 15, 60], [24, 15, 63], [26, 16, 65], [27, 16, 68],
    [28, 16, 70], [30, 16, 73], [31, 17, 75], [32, 17, 77], [34, 17, 80], [35, 17, 82], [37, 17, 85], [38, 17, 87],
    [40, 17, 89], [42, 17, 92], [43, 17, 94], [45, 16, 96], [47, 16, 98], [48, 16, 101], [50, 16, 103], [52, 16, 104],
    [53, 15, 106], [55, 15, 108], [57, 15, 110], [59, 15, 111], [60, 15, 113], [62, 15, 114], [64, 15, 115], [66, 15, 116],
    [67, 15, 117], [69, 15, 118], [71, 15, 119], [72, 16, 120], [74, 16, 121], [75, 16, 121], [77, 17, 122], [79, 17, 123],
    [80, 18, 123], [82, 18, 124], [83, 19, 124], [85, 19, 125], [87, 20, 125], [88, 21, 126], [90, 21, 126], [91, 22, 126],
    [93, 23, 126], [94, 23, 127], [96, 24, 127], [97, 24, 127], [99, 25, 127], [101, 26, 128], [102, 26, 128], [104, 27, 128],
    [105, 28, 128], [107, 28, 128], [108, 29, 128], [110, 30, 129], [111, 30, 129], [113, 31, 129], [115, 31, 129], [116, 32, 129],
    [118, 33, 129], [119, 33, 129], [121, 34, 129], [122, 34, 129], [124, 35, 129], [126, 36, 129], [127, 36, 129], [129, 37, 129],
    [130, 37, 129], [132, 38, 129], [133, 38, 129], [135, 39, 129], [137, 40, 129], [138, 40, 129], [140, 41, 128], [141, 41, 128],
    [143, 42, 128], [145, 42, 128], [146, 43, 128], [148, 43, 128], [149, 44, 128], [151, 44, 127], [153, 45, 127], [154, 45, 127],
    [156, 46, 127], [158, 46, 126], [159, 47, 126], [161, 47, 126], [163, 48, 126], [164, 48, 125], [166, 49, 125], [167, 49, 125],
    [169, 50, 124], [171, 51, 124], [172, 51, 123], [174, 52, 123], [176, 52, 123], [177, 53, 122], [179, 53, 122], [181, 54, 121],
    [182, 54, 121], [184, 55, 120], [185, 55, 120], [187, 56, 119], [189, 57, 119], [190, 57, 118], [192, 58, 117], [194, 58, 117],
    [195, 59, 116], [197, 60, 116], [198, 60, 115], [200, 61, 114], [202, 62, 114], [203, 62, 113], [205, 63, 112], [206, 64, 112],
    [208, 65, 111], [209, 66, 110], [211, 66, 109], [212, 67, 109], [214, 68, 108], [215, 69, 107], [217, 70, 106], [218, 71, 105],
    [220, 72, 105], [221, 73, 104], [222, 74, 103], [224, 75, 102], [225, 76, 102], [226, 77, 101], [228, 78, 100], [229, 80, 99],
    [230, 81, 98], [231, 82, 98], [232, 84, 97], [234, 85, 96], [235, 86, 96], [236, 88, 95], [237, 89, 95], [238, 91, 94],
    [238, 93, 93], [239, 94, 93], [240, 96, 93], [241, 97, 92], [242, 99, 92], [243, 101, 92], [243, 103, 91], [244, 104, 91],
    [245, 106, 91], [245, 108, 91], [246, 110, 91], [246, 112, 91], [247, 113, 91], [247, 115, 92], [248, 117, 92], [248, 119, 92],
    [249, 121, 92], [249, 123, 93], [249, 125, 93], [250, 127, 94], [250, 128, 94], [250, 130, 95], [251, 132, 96], [251, 134, 96],
    [251, 136, 97], [251, 138, 98], [252, 140, 99], [252, 142, 99], [252, 144, 100], [252, 146, 101], [252, 147, 102], [253, 149, 103],
    [253, 151, 104], [253, 153, 105], [253, 155, 106], [253, 157, 107], [253, 159, 108], [253, 161, 110], [253, 162, 111], [253, 164, 112],
    [254, 166, 113], [254, 168, 115], [254, 170, 116], [254, 172, 117], [254, 174, 118], [254, 175, 120], [254, 177, 121], [254, 179, 123],
    [254, 181, 124], [254, 183, 125], [254, 185, 127], [254, 187, 128], [254, 188, 130], [254, 190, 131], [254, 192, 133], [254, 194, 134],
    [254, 196, 136], [254, 198, 137], [254, 199, 139], [254, 201, 141], [254, 203, 142], [253, 205, 144], [253, 207, 146], [253, 209, 147],
    [253, 210, 149], [253, 212, 151], [253, 214, 152], [253, 216, 154], [253, 218, 156], [253, 220, 157], [253, 221, 159], [253, 223, 161],
    [253, 225, 163], [252, 227, 165], [252, 229, 166], [252, 230, 168], [252, 232, 170], [252, 234, 172], [252, 236, 174], [252, 238, 176],
    [252, 240, 177], [252, 241, 179], [252, 243, 181], [252, 245, 183], [251, 247, 185], [251, 249, 187], [251, 250, 189], [251, 252, 191],
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_interpolates_linearly_as_numpy() {
        // np.percentile([4, 1, 3, 2], 95) = 3.85; 50 -> 2.5; 0 and 100 are the extremes.
        let v = [4.0, 1.0, 3.0, 2.0];
        assert!((percentile(&v, 95.0) - 3.85).abs() < 1e-6);
        assert_eq!(percentile(&v, 50.0), 2.5);
        assert_eq!((percentile(&v, 0.0), percentile(&v, 100.0)), (1.0, 4.0));
    }

    #[test]
    fn colouring_clips_above_the_95th_percentile() {
        let data: Vec<f32> = (0..100).map(|i| i as f32).collect();
        let rgb = colorize(&Map::new(1, 100, data));
        assert_eq!(&rgb[0..3], &magma(0.0));
        assert_eq!(&rgb[99 * 3..], &magma(1.0));
        assert_eq!(&rgb[98 * 3..99 * 3], &magma(1.0));
    }
}

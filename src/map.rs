//! The one 2-D map type: a depth, disparity or ground-truth map, row-major, with the
//! resamplings the evaluation protocols use.

/// A single-channel map `[height, width]`, row-major (depth, disparity, ground truth; 0 = no
/// value where a map has holes).
#[derive(Clone, Debug, PartialEq)]
pub struct Map {
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

impl Map {
    pub fn new(height: usize, width: usize, data: Vec<f32>) -> Self {
        assert_eq!(data.len(), height * width, "map: {height}x{width} does not hold {} values", data.len());
        Self { height, width, data }
    }

    /// The same map with `f` applied to every value.
    pub fn map_values(&self, f: impl Fn(f32) -> f32) -> Self {
        Self { height: self.height, width: self.width, data: self.data.iter().map(|&v| f(v)).collect() }
    }

    /// Mirrored left to right (the flip augmentation).
    pub fn flip_horizontal(&mut self) {
        for row in self.data.chunks_mut(self.width) {
            row.reverse();
        }
    }

    /// Rows `rows` of the map.
    pub fn rows(&self, rows: std::ops::Range<usize>) -> Self {
        let data = self.data[rows.start * self.width..rows.end * self.width].to_vec();
        Self { height: rows.len(), width: self.width, data }
    }

    /// Bilinear resize with half-pixel centres (OpenCV `INTER_LINEAR`, PyTorch
    /// `align_corners=False`), as [`crate::ops::resize::forward`].
    pub fn resize_bilinear(&self, height: usize, width: usize) -> Self {
        if (self.height, self.width) == (height, width) {
            return self.clone();
        }
        let data = crate::ops::resize::forward(&self.data, 1, self.height, self.width, height, width);
        Self { height, width, data }
    }

    /// Ground truth with holes (0 = none) at the training size, for a loss: where the map is
    /// at least that size, each cell takes the nearest (smallest positive) depth among the
    /// pixels whose index `floor(src * out / in)` falls in it, so that a sparse LiDAR map keeps
    /// its points and an occluding edge stays the occluder's; a smaller map is enlarged by
    /// [`Self::resize_nearest`].
    pub fn pool_nearest(&self, height: usize, width: usize) -> Self {
        if (self.height, self.width) == (height, width) {
            return self.clone();
        }
        if self.height < height || self.width < width {
            return self.resize_nearest(height, width);
        }
        let mut data = vec![0f32; height * width];
        for y in 0..self.height {
            let ty = y * height / self.height;
            for x in 0..self.width {
                let v = self.data[y * self.width + x];
                let cell = &mut data[ty * width + x * width / self.width];
                if v > 0.0 && (*cell == 0.0 || v < *cell) {
                    *cell = v;
                }
            }
        }
        Self { height, width, data }
    }

    /// OpenCV's `INTER_NEAREST`: source index `floor(dst * in / out)`.
    pub fn resize_nearest(&self, height: usize, width: usize) -> Self {
        let (sy, sx) = (self.height as f64 / height as f64, self.width as f64 / width as f64);
        let data = (0..height * width)
            .map(|p| {
                let (y, x) = (p / width, p % width);
                let (iy, ix) =
                    (((y as f64 * sy) as usize).min(self.height - 1), ((x as f64 * sx) as usize).min(self.width - 1));
                self.data[iy * self.width + ix]
            })
            .collect();
        Self { height, width, data }
    }

    /// `n` maps of one size from a stacked `[n, height, width]` buffer.
    pub fn split_stack(data: &[f32], n: usize, height: usize, width: usize) -> Vec<Self> {
        (0..n).map(|i| Self::new(height, width, data[i * height * width..(i + 1) * height * width].to_vec())).collect()
    }
}

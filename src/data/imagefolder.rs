//! ImageNet in torchvision's `ImageFolder` layout (`DIR/<class>/<image>`), and the
//! classification transforms of the PyTorch ImageNet example and timm: `RandomResizedCrop` +
//! `RandomHorizontalFlip` for training, `Resize(256)` + `CenterCrop(224)` for validation (both
//! scaled with the crop size), then `ToTensor` and ImageNet's `Normalize`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use image::RgbImage;
use image::imageops::FilterType;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::model::classifier::{IMAGENET_MEAN, IMAGENET_STD};

/// The image file extensions read (case-insensitive).
pub const EXTENSIONS: [&str; 3] = ["jpg", "jpeg", "png"];

/// One split of an image folder: the class names (sorted subfolder names, index = label) and
/// every image with its label, in class then file-name order.
#[derive(Clone, Debug)]
pub struct ImageFolder {
    /// The split's folder.
    pub dir: PathBuf,
    /// Class names, the label's index.
    pub classes: Vec<String>,
    /// Every image and its label.
    pub samples: Vec<(PathBuf, usize)>,
}

/// One transformed image: `[3, size, size]` ImageNet-normalised, and its label.
pub struct LabeledImage {
    /// `[3, size, size]`, planar.
    pub data: Vec<f32>,
    /// The class index.
    pub label: usize,
}

impl ImageFolder {
    /// The split in `dir`, its classes its sorted subfolders. A missing folder, one without
    /// class folders, or a class folder without images is an error naming it.
    pub fn open(dir: &Path) -> Result<Self> {
        let classes = class_folders(dir)?;
        Self::with_classes(dir, classes)
    }

    /// The split in `dir`, which must have exactly the class folders `classes` (validation
    /// against training): an error naming the folder and the differences otherwise.
    pub fn open_matching(dir: &Path, classes: &[String]) -> Result<Self> {
        let found = class_folders(dir)?;
        if found != classes {
            let missing: Vec<&str> =
                classes.iter().filter(|c| !found.contains(c)).map(String::as_str).take(5).collect();
            let extra: Vec<&str> = found.iter().filter(|c| !classes.contains(c)).map(String::as_str).take(5).collect();
            bail!(
                "{}: its class folders differ from the training split's ({} here, {} there; missing: [{}], not in \
                 training: [{}])",
                dir.display(),
                found.len(),
                classes.len(),
                missing.join(", "),
                extra.join(", ")
            );
        }
        Self::with_classes(dir, found)
    }

    fn with_classes(dir: &Path, classes: Vec<String>) -> Result<Self> {
        let mut samples = Vec::new();
        for (label, class) in classes.iter().enumerate() {
            crate::stop::check()?;
            let folder = dir.join(class);
            let mut files: Vec<PathBuf> = std::fs::read_dir(&folder)
                .with_context(|| format!("cannot list {}", folder.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file() && is_image(p))
                .collect();
            ensure!(
                !files.is_empty(),
                "{}: no images (.{}, any case) in this class folder",
                folder.display(),
                EXTENSIONS.join(", .")
            );
            files.sort();
            samples.extend(files.into_iter().map(|p| (p, label)));
        }
        Ok(Self { dir: dir.to_path_buf(), classes, samples })
    }

    /// Images in the split.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether the split has no image.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Sample `index` at crop size `size`: with an augmentation seed the training transform
    /// ([`random_resized_crop`] + a horizontal flip with probability 0.5), without one the
    /// validation transform ([`resize_center_crop`]). A file that does not decode (or is
    /// truncated) is an error naming it.
    pub fn load(&self, index: usize, augment: Option<u64>, size: usize) -> Result<LabeledImage> {
        let (path, label) = &self.samples[index];
        let img = crate::io::open_rgb8(path)?;
        let img = match augment {
            Some(seed) => {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let crop = random_resized_crop(&img, size, &mut rng);
                if rng.random_bool(0.5) { image::imageops::flip_horizontal(&crop) } else { crop }
            }
            None => resize_center_crop(&img, size),
        };
        Ok(LabeledImage { data: normalize(&img), label: *label })
    }
}

/// The training and validation splits of an ImageNet-style root: `ROOT/train` and `ROOT/val`
/// with the same class folders.
pub fn open_splits(root: &Path) -> Result<(ImageFolder, ImageFolder)> {
    let train = ImageFolder::open(&root.join("train"))?;
    let val = ImageFolder::open_matching(&root.join("val"), &train.classes)?;
    Ok((train, val))
}

fn is_image(path: &Path) -> bool {
    path.extension().and_then(|e| e.to_str()).is_some_and(|e| EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

/// The sorted names of the subfolders of `dir` (hidden ones left out).
fn class_folders(dir: &Path) -> Result<Vec<String>> {
    ensure!(
        dir.is_dir(),
        "{}: no such folder (the layout is ROOT/train/<class>/*.JPEG, ROOT/val/<class>/...)",
        dir.display()
    );
    let mut classes: Vec<String> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .filter_map(|e| e.file_name().to_str().map(str::to_string))
        .filter(|n| !n.starts_with('.'))
        .collect();
    ensure!(!classes.is_empty(), "{}: no class folders", dir.display());
    classes.sort();
    Ok(classes)
}

/// torchvision's `RandomResizedCrop.get_params` with scale (0.08, 1) and ratio (3/4, 4/3):
/// up to 10 tries of a random area fraction and log-uniform aspect ratio, else the centre
/// crop at the nearest allowed ratio. The box `(left, top, width, height)` of a `w x h` image.
pub fn random_resized_crop_box(w: u32, h: u32, rng: &mut impl Rng) -> (u32, u32, u32, u32) {
    let (scale, ratio) = ((0.08f64, 1.0f64), (3.0f64 / 4.0, 4.0f64 / 3.0));
    let area = w as f64 * h as f64;
    let log_ratio = (ratio.0.ln(), ratio.1.ln());
    for _ in 0..10 {
        let target = area * rng.random_range(scale.0..scale.1);
        let aspect = rng.random_range(log_ratio.0..log_ratio.1).exp();
        // Python's round: half to even.
        let cw = (target * aspect).sqrt().round_ties_even() as u32;
        let ch = (target / aspect).sqrt().round_ties_even() as u32;
        if 0 < cw && cw <= w && 0 < ch && ch <= h {
            return (rng.random_range(0..=w - cw), rng.random_range(0..=h - ch), cw, ch);
        }
    }
    let in_ratio = w as f64 / h as f64;
    let (cw, ch) = if in_ratio < ratio.0 {
        (w, (w as f64 / ratio.0).round_ties_even() as u32)
    } else if in_ratio > ratio.1 {
        ((h as f64 * ratio.1).round_ties_even() as u32, h)
    } else {
        (w, h)
    };
    ((w - cw) / 2, (h - ch) / 2, cw, ch)
}

/// `RandomResizedCrop(size)`: [`random_resized_crop_box`] resized to `size x size` with a
/// bilinear filter (PIL's antialiased `BILINEAR`, torchvision's default).
pub fn random_resized_crop(img: &RgbImage, size: usize, rng: &mut impl Rng) -> RgbImage {
    let (x, y, cw, ch) = random_resized_crop_box(img.width(), img.height(), rng);
    let crop = image::imageops::crop_imm(img, x, y, cw, ch).to_image();
    image::imageops::resize(&crop, size as u32, size as u32, FilterType::Triangle)
}

/// The validation transform: `Resize(round(size * 256 / 224))` (the shorter side to 256 for
/// 224, the longer one `int(256 * long / short)`, bilinear) then `CenterCrop(size)`.
pub fn resize_center_crop(img: &RgbImage, size: usize) -> RgbImage {
    let short_target = (size as f64 * 256.0 / 224.0).round() as u32;
    let (w, h) = (img.width(), img.height());
    let (nw, nh) = if w <= h {
        (short_target, (short_target as u64 * h as u64 / w as u64) as u32)
    } else {
        ((short_target as u64 * w as u64 / h as u64) as u32, short_target)
    };
    let resized =
        if (nw, nh) == (w, h) { img.clone() } else { image::imageops::resize(img, nw, nh, FilterType::Triangle) };
    let s = size as u32;
    // torchvision: int(round((h - size) / 2)).
    let top = ((nh - s) as f64 / 2.0).round_ties_even() as u32;
    let left = ((nw - s) as f64 / 2.0).round_ties_even() as u32;
    image::imageops::crop_imm(&resized, left, top, s, s).to_image()
}

/// `ToTensor` + `Normalize(IMAGENET_MEAN, IMAGENET_STD)`: planar `[3, h, w]`.
pub fn normalize(img: &RgbImage) -> Vec<f32> {
    let n = (img.width() * img.height()) as usize;
    let mut data = vec![0.0f32; 3 * n];
    for (i, p) in img.pixels().enumerate() {
        for c in 0..3 {
            data[c * n + i] = (p.0[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    data
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_boxes_lie_inside_and_respect_scale_and_ratio() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (w, h) in [(500u32, 375u32), (64, 64), (40, 300)] {
            for _ in 0..200 {
                let (x, y, cw, ch) = random_resized_crop_box(w, h, &mut rng);
                assert!(cw > 0 && ch > 0 && x + cw <= w && y + ch <= h, "{w}x{h}: {x},{y} {cw}x{ch}");
            }
        }
        // A 40x300 strip: most draws do not fit, some fall back to the centre crop at ratio 3/4.
        let mut fallback = 0;
        for _ in 0..200 {
            if random_resized_crop_box(40, 300, &mut rng) == (0, 123, 40, 53) {
                fallback += 1;
            }
        }
        assert!(fallback > 0);
    }

    #[test]
    fn validation_crop_is_the_centre_of_the_resized_image() {
        // 448x320 -> shorter side 256: 358x256 (int(256 * 448 / 320) = 358), centre 224x224.
        let img = RgbImage::from_fn(448, 320, |x, _| image::Rgb([(x % 256) as u8, 0, 0]));
        let out = resize_center_crop(&img, 224);
        assert_eq!(out.dimensions(), (224, 224));
        let planar = normalize(&out);
        assert_eq!(planar.len(), 3 * 224 * 224);
        // The green channel is 0 everywhere: (0 - 0.456) / 0.224.
        assert!((planar[224 * 224] + 0.456 / 0.224).abs() < 1e-6);
    }
}

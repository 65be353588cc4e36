//! The frame cache's format, chosen by measurement (docs/own-camera.md, "Hours of video"):
//! raw RGB rows read with one positioned read against PNG (the `image` crate's lossless
//! codec, its fast and default compression), on real KITTI frames at 352x192 (or any images
//! given): frames/s written and read back, bytes per frame.
//!
//!   cargo run --release --example frame_formats -- IMAGE...

use std::io::Write;
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let paths: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(!paths.is_empty(), "give some images");
    let frames: Vec<image::RgbImage> = paths
        .iter()
        .map(|p| Ok(swindepth::io::resize_lanczos(swindepth::io::open_rgb8(std::path::Path::new(p))?, 352, 192)))
        .collect::<anyhow::Result<_>>()?;
    // 300 frames: the images repeated.
    let frames: Vec<&image::RgbImage> = frames.iter().cycle().take(300).collect();
    let dir = std::env::temp_dir().join(format!("frame-formats-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let raw = dir.join("frames.rgb");
    let t = Instant::now();
    let mut f = std::io::BufWriter::new(std::fs::File::create(&raw)?);
    for img in &frames {
        f.write_all(img.as_raw())?;
    }
    f.into_inner()?.sync_all()?;
    let write_raw = frames.len() as f64 / t.elapsed().as_secs_f64();
    let file = std::fs::File::open(&raw)?;
    let bytes = 352 * 192 * 3;
    let t = Instant::now();
    for round in 0..10 {
        for i in 0..frames.len() {
            let mut buf = vec![0u8; bytes];
            std::os::unix::fs::FileExt::read_exact_at(
                &file,
                &mut buf,
                (((i * 7 + round) % frames.len()) * bytes) as u64,
            )?;
            std::hint::black_box(&buf);
        }
    }
    let read_raw = 10.0 * frames.len() as f64 / t.elapsed().as_secs_f64();
    println!("| raw RGB rows, pread | {bytes} | {write_raw:.0} | {read_raw:.0} |");
    use image::codecs::png::{CompressionType, FilterType, PngDecoder, PngEncoder};
    for (name, compression) in [("PNG, fast", CompressionType::Fast), ("PNG, default", CompressionType::Default)] {
        let t = Instant::now();
        let encoded: Vec<Vec<u8>> = frames
            .iter()
            .map(|img| {
                let mut v = Vec::new();
                let e = PngEncoder::new_with_quality(&mut v, compression, FilterType::Adaptive);
                image::ImageEncoder::write_image(e, img.as_raw(), 352, 192, image::ExtendedColorType::Rgb8).unwrap();
                v
            })
            .collect();
        let write = frames.len() as f64 / t.elapsed().as_secs_f64();
        let t = Instant::now();
        for v in &encoded {
            let d = PngDecoder::new(std::io::Cursor::new(v))?;
            let img = image::DynamicImage::from_decoder(d)?;
            std::hint::black_box(img);
        }
        let read = frames.len() as f64 / t.elapsed().as_secs_f64();
        let size = encoded.iter().map(Vec::len).sum::<usize>() / encoded.len();
        println!("| {name} | {size} | {write:.0} | {read:.0} |");
    }
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}

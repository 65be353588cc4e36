//! This machine's single-precision matrix-product peak through the `gemm` crate (the one our
//! convolutions and burn-flex's matmul call), at the thread count of `RAYON_NUM_THREADS`
//! (default 2), for square products and the shapes of the SwinDepth forward's linear layers.
//! The ceiling against which the forward's GFLOP/s is read (README, Performance).
//!
//! ```text
//! cargo run --release --example sgemm_peak
//! ```

use std::time::Instant;

fn gflops(m: usize, n: usize, k: usize, threads: usize) -> f64 {
    let a = vec![1.0f32; m * k];
    let b = vec![0.5f32; k * n];
    let mut c = vec![0.0f32; m * n];
    let par = if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    let mut best = f64::MAX;
    let reps = (2e10 / (2.0 * (m * n * k) as f64)).clamp(3.0, 200.0) as usize;
    for _ in 0..reps {
        let t0 = Instant::now();
        // SAFETY: row-major extents match the three buffers.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                c.as_mut_ptr(),
                1,
                n as isize,
                false,
                a.as_ptr(),
                1,
                k as isize,
                b.as_ptr(),
                1,
                n as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                par,
            );
        }
        best = best.min(t0.elapsed().as_secs_f64());
    }
    std::hint::black_box(&c);
    2.0 * (m * n * k) as f64 / best / 1e9
}

fn main() {
    let threads: usize = std::env::var("RAYON_NUM_THREADS").ok().and_then(|s| s.parse().ok()).unwrap_or(2);
    let _ = rayon::ThreadPoolBuilder::new().num_threads(threads).build_global();
    println!("sgemm (gemm crate), {threads} threads, best of repeated runs:");
    for s in [512usize, 1024, 2048] {
        println!("  {s}^3: {:.0} GFLOP/s", gflops(s, s, s, threads));
    }
    // Tokens x in -> out of the forward's linear layers (qkv, MLP) at 640x192.
    for (name, m, k, n) in [
        ("stage 1 mlp fc1 (30720 x 64 -> 256)", 30720, 64, 256),
        ("stage 2 mlp fc1 (7680 x 128 -> 512)", 7680, 128, 512),
        ("stage 3 qkv (1920 x 256 -> 768)", 1920, 256, 768),
        ("stage 3 mlp fc1 (1920 x 256 -> 1024)", 1920, 256, 1024),
        ("stage 3 mlp fc2 (1920 x 1024 -> 256)", 1920, 1024, 256),
        ("stage 4 mlp fc1 (480 x 512 -> 2048)", 480, 512, 2048),
    ] {
        println!("  {name}: {:.0} GFLOP/s", gflops(m, n, k, threads));
    }
}

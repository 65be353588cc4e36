//! Project-owned kernels for the hot paths, each a backend operation with a hand-written
//! backward registered with burn's autodiff (burn's `extension` feature). Every kernel file
//! has the same shape: the raw-buffer `forward`/`backward`, the backend registration, one
//! public operation, and `reference`, the same operation composed of burn ops. The public
//! operation chooses its path one way: the kernel where [`kernel_runs`] (and the shape is
//! one it handles), `reference` otherwise; the tests compare the two.

/// Defines `$name` as a copy of `$inner` compiled with AVX2 and FMA enabled, which runs a
/// second copy compiled with AVX-512 (F and VL) as well where the CPU has it (LLVM then
/// vectorises 16 wide). `$inner` must be `#[inline(always)]` so that its body is compiled
/// for those features. Call it only where [`has_avx2_fma`] holds.
macro_rules! avx2_variant {
    ($name:ident => $inner:ident($($arg:ident: $ty:ty),* $(,)?)) => {
        #[cfg(target_arch = "x86_64")]
        unsafe fn $name($($arg: $ty),*) {
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2($($arg: $ty),*) {
                // SAFETY: the caller upholds `$inner`'s contract.
                #[allow(unused_unsafe)]
                unsafe { $inner($($arg),*) }
            }
            #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
            unsafe fn avx512($($arg: $ty),*) {
                // SAFETY: the caller upholds `$inner`'s contract.
                #[allow(unused_unsafe)]
                unsafe { $inner($($arg),*) }
            }
            // SAFETY: the caller checked AVX2 and FMA; AVX-512 is checked here.
            unsafe { if $crate::ops::has_avx512() { avx512($($arg),*) } else { avx2($($arg),*) } }
        }
        // Elsewhere the same name runs the portable body (never called: no AVX2 there).
        #[cfg(not(target_arch = "x86_64"))]
        #[allow(dead_code)]
        unsafe fn $name($($arg: $ty),*) {
            #[allow(unused_unsafe)]
            unsafe { $inner($($arg),*) }
        }
    };
    // The same for a kernel whose constant arguments (such as a flag that the AVX2 copy may use
    // intrinsics) are given: defines `$name` calling `$inner::<..>`.
    ($name:ident => $inner:ident::<$($extra:tt),+>($($arg:ident: $ty:ty),* $(,)?)) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn $name($($arg: $ty),*) {
            // SAFETY: the caller upholds `$inner`'s contract.
            #[allow(unused_unsafe)]
            unsafe { $inner::<$($extra),+>($($arg),*) }
        }
    };
    // The same for a kernel generic over a constant `N` (and constant arguments after it, such
    // as the instruction-set level its copies use intrinsics for): defines `$name::<N>`.
    ($name:ident<const N: usize> => $($rest:tt)*) => {
        avx2_variant!(@features "avx2,fma", $name<const N: usize> => $($rest)*);
    };
    (@features $features:literal, $name:ident<const N: usize> => $inner:ident::<N $(, $extra:tt)*>(
        $($arg:ident: $ty:ty),* $(,)?
    )) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        unsafe fn $name<const N: usize>($($arg: $ty),*) {
            // SAFETY: the caller upholds `$inner`'s contract.
            #[allow(unused_unsafe)]
            unsafe { $inner::<N $(, $extra)*>($($arg),*) }
        }
    };
}

/// Defines `$name::<N>` as a copy of `$inner::<N, AVX512>` compiled with AVX-512 (F and VL)
/// as well as AVX2 and FMA, as the const arm of [`avx2_variant`]. Call it only where
/// [`has_avx512`] holds.
macro_rules! avx512_variant {
    ($name:ident<const N: usize> => $($rest:tt)*) => {
        avx2_variant!(@features "avx512f,avx512vl,avx2,fma", $name<const N: usize> => $($rest)*);
    };
}

/// Instruction-set levels for kernels generic over the one they are compiled for (a constant
/// argument): the portable body, the AVX2+FMA copy, the AVX-512 copy.
pub(crate) const PORTABLE: u8 = 0;
pub(crate) const AVX2: u8 = 1;
pub(crate) const AVX512: u8 = 2;

pub mod adam;
pub mod batch_norm;
pub mod conv;
pub mod gelu;
pub mod grid_sample;
pub mod layer_norm;
pub mod linear;
pub mod math;
pub mod photometric;
pub mod projection;
pub mod resize;
pub mod resize_conv;
pub mod window_attention;

use std::borrow::Cow;
use std::mem::MaybeUninit;

use burn::backend::DispatchDevice;
use burn::backend::flex::FlexTensor;
use burn::tensor::{Device, TensorData};

/// Whether the project kernels run for tensors on `device`: Flex (or an autodiff device
/// wrapping it).
pub fn kernel_runs(device: &Device) -> bool {
    matches!(device.clone().inner().as_dispatch(), DispatchDevice::Flex(_))
}

/// Whether the project's CubeCL kernels run for tensors on `device`: a device of the `gpu`
/// feature's wgpu backend (or an autodiff device wrapping one). Only the kernels that have a
/// CubeCL version ask.
pub fn cube_kernel_runs(device: &Device) -> bool {
    #[cfg(feature = "gpu")]
    {
        matches!(device.clone().inner().as_dispatch(), DispatchDevice::Cube(_))
    }
    #[cfg(not(feature = "gpu"))]
    {
        let _ = device;
        false
    }
}

/// The highest instruction-set level the kernels may use: all the CPU has, unless the
/// environment variable `SWINDEPTH_SIMD` (`portable`, `avx2` or `avx512`) caps it, so that the
/// tests run every copy of the kernels on a CPU that has AVX-512 (`.ci/run` does).
fn simd_cap() -> u8 {
    static CAP: std::sync::OnceLock<u8> = std::sync::OnceLock::new();
    *CAP.get_or_init(|| match std::env::var("SWINDEPTH_SIMD").as_deref() {
        Err(_) | Ok("avx512") => AVX512,
        Ok("avx2") => AVX2,
        Ok("portable") => PORTABLE,
        Ok(other) => {
            eprintln!("warning: SWINDEPTH_SIMD={other:?} is not portable, avx2 or avx512; using what the CPU has");
            AVX512
        }
    })
}

/// Whether the CPU has AVX2 and FMA: kernels then run a copy compiled for them (the
/// default binary stays portable to any x86-64).
pub(crate) fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static SIMD: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *SIMD.get_or_init(|| simd_cap() >= AVX2 && is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"))
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Whether the CPU has AVX-512 F and VL (as well as AVX2 and FMA): the kernels that have an
/// AVX-512 copy run it.
pub(crate) fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static SIMD: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *SIMD.get_or_init(|| {
            simd_cap() >= AVX512
                && has_avx2_fma()
                && is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512vl")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// A raw pointer that may cross rayon's thread boundary; every user writes disjoint indices.
#[derive(Clone, Copy)]
pub(crate) struct SendPtr(pub *mut f32);
// SAFETY: only used for writes to disjoint elements from parallel tasks.
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}
impl SendPtr {
    #[inline]
    pub(crate) fn get(self) -> *mut f32 {
        self.0
    }
}

pub(crate) fn dims(t: &FlexTensor) -> Vec<usize> {
    t.layout().shape().to_vec()
}

/// The elements of a float32 tensor in row-major order, borrowed when already contiguous.
pub(crate) fn flex_to_vec(t: &FlexTensor) -> Cow<'_, [f32]> {
    match t.as_slice::<f32>() {
        Some(s) => Cow::Borrowed(s),
        None => Cow::Owned(t.to_contiguous().into_data().try_into_vec::<f32>().expect("float32 tensor")),
    }
}

/// A float32 tensor's elements in row-major order as an owned vector: the tensor's own buffer
/// where it holds it alone and whole (no copy), else a copy.
pub(crate) fn flex_into_vec(t: FlexTensor) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("float32 tensor")
}

pub(crate) fn flex_from_vec(data: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(data, shape))
}

/// [`transpose`] over the pool's threads, for the large and narrow matrices of the weight
/// regrouping (`[Cout*Cin, k*k]` and back: the pose ResNet's 11 M weights are regrouped on
/// every pass). The long side is cut into bands; a band reads its part of `src` (a few KB,
/// in L1) once per short-side index and writes one contiguous run of `dst` each time.
pub(crate) fn par_transpose(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
    use rayon::prelude::*;
    const BAND: usize = 512;
    let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
    if rows * cols < 1 << 15 {
        return transpose(src, rows, cols, dst);
    }
    if cols >= rows {
        // Bands of src columns: dst rows c0..c1, contiguous, each gathered from `rows` streams.
        dst.par_chunks_mut(BAND * rows).enumerate().for_each(|(b, d)| {
            for (i, out) in d.chunks_exact_mut(rows).enumerate() {
                let c = b * BAND + i;
                for (r, v) in out.iter_mut().enumerate() {
                    *v = src[r * cols + c];
                }
            }
        });
        return;
    }
    // Bands of src rows: band b writes dst[c * rows + r0..r1] for every c, disjoint across bands.
    let ptr = SendPtr(dst.as_mut_ptr());
    (0..rows.div_ceil(BAND)).into_par_iter().for_each(|b| {
        let (r0, r1) = (b * BAND, ((b + 1) * BAND).min(rows));
        let part = &src[r0 * cols..r1 * cols];
        for c in 0..cols {
            // SAFETY: inside dst (c < cols, r1 <= rows), and no other band writes these.
            let out = unsafe { std::slice::from_raw_parts_mut(ptr.get().add(c * rows + r0), r1 - r0) };
            for (v, x) in out.iter_mut().zip(part.iter().skip(c).step_by(cols)) {
                *v = *x;
            }
        }
    });
}

/// A vector of `len` values written by `fill` (no zero-fill first: on fresh pages that is a
/// pass over memory of its own).
///
/// # Safety
/// `fill` must initialise every element.
pub(crate) unsafe fn written(len: usize, fill: impl FnOnce(&mut [MaybeUninit<f32>])) -> Vec<f32> {
    let mut v = Vec::with_capacity(len);
    fill(&mut v.spare_capacity_mut()[..len]);
    // SAFETY: `fill` initialised all `len` elements (the caller's contract).
    unsafe { v.set_len(len) };
    v
}

/// A register of `W` f32 lanes with what [`sum_rows`] needs: the AVX2 copies' `__m256` and
/// the AVX-512 copies' `__m512`. Unsafe throughout: the CPU must have the register's
/// instruction set, and each pointer must hold `W` floats.
#[cfg(target_arch = "x86_64")]
trait Lanes: Copy {
    const W: usize;
    unsafe fn load(p: *const f32) -> Self;
    unsafe fn store(self, p: *mut f32);
    unsafe fn splat(a: f32) -> Self;
    unsafe fn zero() -> Self;
    /// `self + a b`, rounded once.
    unsafe fn fma(self, a: Self, b: Self) -> Self;
}

/// [`Lanes`] for one register type through its intrinsics.
#[cfg(target_arch = "x86_64")]
macro_rules! lanes {
    ($t:ty, $w:literal, $load:ident, $store:ident, $splat:ident, $zero:ident, $fma:ident) => {
        impl Lanes for $t {
            const W: usize = $w;
            #[inline(always)]
            unsafe fn load(p: *const f32) -> Self {
                unsafe { std::arch::x86_64::$load(p) }
            }
            #[inline(always)]
            unsafe fn store(self, p: *mut f32) {
                unsafe { std::arch::x86_64::$store(p, self) }
            }
            #[inline(always)]
            unsafe fn splat(a: f32) -> Self {
                unsafe { std::arch::x86_64::$splat(a) }
            }
            #[inline(always)]
            unsafe fn zero() -> Self {
                unsafe { std::arch::x86_64::$zero() }
            }
            #[inline(always)]
            unsafe fn fma(self, a: Self, b: Self) -> Self {
                unsafe { std::arch::x86_64::$fma(a, b, self) }
            }
        }
    };
}
#[cfg(target_arch = "x86_64")]
lanes!(
    std::arch::x86_64::__m256,
    8,
    _mm256_loadu_ps,
    _mm256_storeu_ps,
    _mm256_set1_ps,
    _mm256_setzero_ps,
    _mm256_fmadd_ps
);
#[cfg(target_arch = "x86_64")]
lanes!(
    std::arch::x86_64::__m512,
    16,
    _mm512_loadu_ps,
    _mm512_storeu_ps,
    _mm512_set1_ps,
    _mm512_setzero_ps,
    _mm512_fmadd_ps
);

/// `out (+)= Σ_t c_t x_t` over rows of `out.len()` floats (`out` overwritten unless
/// `accumulate`; every `x_t` at least as long): window attention's rows of scores, `P·V` and
/// the backward's products (the resized convolution keeps its own sum over a constant number
/// of taps, faster on its short columns: `resize_conv::combine`). In the AVX2 and
/// AVX-512 copies (`ISA`) each register of `out` is summed over all the terms and stored once
/// (summing in memory is a chain of store-to-load forwarding, and LLVM had compiled a plain
/// loop over a row of 16 to scalar FMAs with spills), one FMA per term in the terms' order;
/// the rest of a row that is not whole registers, and the portable copy, add in the same
/// order (FMAs where the copy has them).
#[inline(always)]
pub(crate) fn sum_rows<'a, const ISA: u8>(
    out: &mut [f32],
    accumulate: bool,
    terms: impl Iterator<Item = (f32, &'a [f32])> + Clone,
) {
    let n = out.len();
    for (_, x) in terms.clone() {
        assert!(x.len() >= n, "sum_rows: a row of {} for {n} outputs", x.len());
    }
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{__m256, __m512};
        // SAFETY: ISA is AVX512 only in the AVX-512 copies and AVX2 or above only in the AVX2
        // and AVX-512 copies, which run only where the CPU has those instruction sets; every
        // row holds n floats (checked above).
        if ISA == AVX512 {
            done = unsafe { lanes_sum::<__m512>(out, accumulate, terms.clone()) };
        } else if ISA >= AVX2 {
            done = unsafe { lanes_sum::<__m256>(out, accumulate, terms.clone()) };
        }
    }
    for k in done..n {
        let mut acc = if accumulate { out[k] } else { 0.0 };
        for (c, x) in terms.clone() {
            acc = if ISA >= AVX2 { c.mul_add(x[k], acc) } else { acc + c * x[k] };
        }
        out[k] = acc;
    }
}

/// [`sum_rows`] in registers of `L` over the whole registers of `out`: returns how many
/// floats it wrote. The caller checked that every row holds `out.len()` floats.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn lanes_sum<'a, L: Lanes>(
    out: &mut [f32],
    accumulate: bool,
    terms: impl Iterator<Item = (f32, &'a [f32])> + Clone,
) -> usize {
    let whole = out.len() - out.len() % L::W;
    for k in (0..whole).step_by(L::W) {
        // SAFETY: the caller's instruction set; k + W <= n, and every row holds n floats.
        unsafe {
            let mut r = if accumulate { L::load(out.as_ptr().add(k)) } else { L::zero() };
            for (c, x) in terms.clone() {
                r = r.fma(L::splat(c), L::load(x.as_ptr().add(k)));
            }
            r.store(out.as_mut_ptr().add(k));
        }
    }
    whole
}

/// `dst` `[cols, rows]` = `src` `[rows, cols]` transposed, in 8x8 blocks (weight regrouping
/// and plane transposes of the kernels).
#[inline(always)]
pub(crate) fn transpose(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
    const B: usize = 8;
    for r0 in (0..rows).step_by(B) {
        for c0 in (0..cols).step_by(B) {
            for r in r0..(r0 + B).min(rows) {
                for c in c0..(c0 + B).min(cols) {
                    dst[c * rows + r] = src[r * cols + c];
                }
            }
        }
    }
}

/// [`transpose`] of the `rows x cols` matrix whose rows start `src_rs` apart in `src`. In the
/// kernels' copies for AVX2 and above (`ISA`) full 8x8 blocks are eight 8-wide loads, 24
/// shuffles and eight stores instead of 64 scalar strided stores (the scalar blocks were a
/// quarter of the resized convolution's passes).
#[inline(always)]
pub(crate) fn transpose_strided<const ISA: u8>(src: &[f32], rows: usize, cols: usize, src_rs: usize, dst: &mut [f32]) {
    assert!(rows == 0 || (src_rs >= cols && src.len() >= (rows - 1) * src_rs + cols), "transpose: source too small");
    assert!(dst.len() >= rows * cols, "transpose: destination too small");
    #[cfg(target_arch = "x86_64")]
    if ISA >= AVX2 {
        use std::arch::x86_64::*;
        let (fr, fc) = (rows - rows % 8, cols - cols % 8);
        for r0 in (0..fr).step_by(8) {
            for c0 in (0..fc).step_by(8) {
                // SAFETY: ISA is AVX2 or above only in the AVX2 and AVX-512 copies, which run
                // only where the CPU has AVX2; rows r0..r0+8 and columns c0..c0+8 lie inside both matrices (checked
                // sizes, full blocks only).
                unsafe {
                    let s = src.as_ptr().add(r0 * src_rs + c0);
                    let r: [__m256; 8] = std::array::from_fn(|i| _mm256_loadu_ps(s.add(i * src_rs)));
                    let t = [
                        _mm256_unpacklo_ps(r[0], r[1]),
                        _mm256_unpackhi_ps(r[0], r[1]),
                        _mm256_unpacklo_ps(r[2], r[3]),
                        _mm256_unpackhi_ps(r[2], r[3]),
                        _mm256_unpacklo_ps(r[4], r[5]),
                        _mm256_unpackhi_ps(r[4], r[5]),
                        _mm256_unpacklo_ps(r[6], r[7]),
                        _mm256_unpackhi_ps(r[6], r[7]),
                    ];
                    let u = [
                        _mm256_shuffle_ps::<0x44>(t[0], t[2]),
                        _mm256_shuffle_ps::<0xEE>(t[0], t[2]),
                        _mm256_shuffle_ps::<0x44>(t[1], t[3]),
                        _mm256_shuffle_ps::<0xEE>(t[1], t[3]),
                        _mm256_shuffle_ps::<0x44>(t[4], t[6]),
                        _mm256_shuffle_ps::<0xEE>(t[4], t[6]),
                        _mm256_shuffle_ps::<0x44>(t[5], t[7]),
                        _mm256_shuffle_ps::<0xEE>(t[5], t[7]),
                    ];
                    let d = dst.as_mut_ptr().add(c0 * rows + r0);
                    for i in 0..4 {
                        _mm256_storeu_ps(d.add(i * rows), _mm256_permute2f128_ps::<0x20>(u[i], u[i + 4]));
                        _mm256_storeu_ps(d.add((i + 4) * rows), _mm256_permute2f128_ps::<0x31>(u[i], u[i + 4]));
                    }
                }
            }
        }
        // The edges: the last rows % 8 rows, and the last cols % 8 columns of the others.
        for r in fr..rows {
            for c in 0..cols {
                dst[c * rows + r] = src[r * src_rs + c];
            }
        }
        for r in 0..fr {
            for c in fc..cols {
                dst[c * rows + r] = src[r * src_rs + c];
            }
        }
        return;
    }
    if src_rs == cols {
        return transpose(src, rows, cols, dst);
    }
    for r in 0..rows {
        for c in 0..cols {
            dst[c * rows + r] = src[r * src_rs + c];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{AVX2, par_transpose, transpose, transpose_strided};

    avx2_variant!(transpose_avx2 => transpose_strided::<AVX2>(
        src: &[f32], rows: usize, cols: usize, src_rs: usize, dst: &mut [f32]
    ));

    #[test]
    fn simd_transpose_equals_transpose() {
        if !super::has_avx2_fma() {
            eprintln!("skipped: no AVX2 on this CPU");
            return;
        }
        for (rows, cols) in [(8, 8), (16, 24), (96, 640), (13, 21), (7, 5), (9, 8), (8, 17), (1, 40)] {
            let src: Vec<f32> = (0..rows * cols).map(|i| i as f32).collect();
            let (mut a, mut b) = (vec![0f32; rows * cols], vec![-1f32; rows * cols]);
            transpose(&src, rows, cols, &mut a);
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            unsafe { transpose_avx2(&src, rows, cols, cols, &mut b) };
            assert_eq!(a, b, "{rows}x{cols}");
            // The same matrix as the first `cols` columns of a wider one.
            let wide: Vec<f32> = (0..rows * (cols + 3))
                .map(|i| {
                    src.get(i / (cols + 3) * cols + i % (cols + 3))
                        .copied()
                        .filter(|_| i % (cols + 3) < cols)
                        .unwrap_or(-9.0)
                })
                .collect();
            let mut c = vec![-1f32; rows * cols];
            // SAFETY: as above.
            unsafe { transpose_avx2(&wide, rows, cols, cols + 3, &mut c) };
            assert_eq!(a, c, "{rows}x{cols} of rows {}", cols + 3);
        }
    }

    #[test]
    fn par_transpose_equals_transpose() {
        // Narrow (weight regrouping), wide (back), bands not dividing the long side, and a
        // small one through the serial path.
        for (rows, cols) in [(64 * 64, 9), (9, 64 * 64), (3 * 1000 + 17, 49), (49, 3017), (40000, 1), (7, 5)] {
            let src: Vec<f32> = (0..rows * cols).map(|i| i as f32).collect();
            let (mut a, mut b) = (vec![0f32; rows * cols], vec![-1f32; rows * cols]);
            transpose(&src, rows, cols, &mut a);
            par_transpose(&src, rows, cols, &mut b);
            assert_eq!(a, b, "{rows}x{cols}");
            assert_eq!(b[rows * cols - 1], src[rows * cols - 1]);
        }
    }
}

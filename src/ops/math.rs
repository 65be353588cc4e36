//! Branch-free float32 `erf` and `exp` that vectorise inside the kernels' loops (libm's are
//! scalar calls): `erf` is Eigen's `generic_fast_erf_float` rational form (odd degree-13
//! numerator, even degree-8 denominator; a few ulp; exactly ±1 beyond ±3.95 as float32 erf),
//! `exp` of a non-positive argument Cephes' `expf` polynomial (GELU, softmax).

/// erf(x), branch-free (see the module documentation).
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = -2.726_142_3e-10f32;
    p = p.mul_add(x2, 2.770_681_4e-8);
    p = p.mul_add(x2, -2.101_024e-6);
    p = p.mul_add(x2, -5.692_506_4e-5);
    p = p.mul_add(x2, -7.349_906_3e-4);
    p = p.mul_add(x2, -2.954_6e-3);
    p = p.mul_add(x2, -1.609_603_3e-2);
    let mut q = -1.456_607_2e-5f32;
    q = q.mul_add(x2, -2.133_740_6e-4);
    q = q.mul_add(x2, -1.682_827e-3);
    q = q.mul_add(x2, -7.373_329e-3);
    q = q.mul_add(x2, -1.426_474e-2);
    // Beyond 3.95 float32 erf is exactly ±1 (the rational form is 1 ulp short of it there,
    // which would leave GELU(-1e4) at -6e-4 instead of 0).
    if x.abs() > 3.95 { 1f32.copysign(x) } else { x * p / q }
}

/// exp(x) for x <= 0 down to float32 underflow (Cephes `expf`: range reduction by ln 2 and a
/// degree-6 polynomial), branch-free.
#[inline(always)]
pub fn exp_neg(x: f32) -> f32 {
    let x = x.max(-87.0);
    let n = (x * std::f32::consts::LOG2_E).round();
    let r = n.mul_add(-0.693_359_4, x);
    let r = n.mul_add(2.121_944_4e-4, r);
    let mut y = 1.987_569_1e-4f32;
    y = y.mul_add(r, 1.398_2e-3);
    y = y.mul_add(r, 8.333_452e-3);
    y = y.mul_add(r, 4.166_579_6e-2);
    y = y.mul_add(r, 0.166_666_65);
    y = y.mul_add(r, 0.5);
    let y = y.mul_add(r * r, r) + 1.0;
    y * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

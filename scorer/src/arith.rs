//! How the kernels multiply-add, chosen at compile time per build of the forward pass:
//! `acc + a * b` rounded twice ([`Plain`], the portable build) or once ([`Fused`], the
//! AVX2+FMA build, where `mul_add` is one instruction).

/// `acc + a * b`, the one arithmetic step every kernel and activation is written in.
pub trait MulAdd {
    /// `acc + a * b`.
    fn mul_add(acc: f32, a: f32, b: f32) -> f32;
}

/// Separate multiply and add (any CPU).
pub struct Plain;

impl MulAdd for Plain {
    #[inline(always)]
    fn mul_add(acc: f32, a: f32, b: f32) -> f32 {
        acc + a * b
    }
}

/// Fused multiply-add: one rounding. Only used where the CPU has FMA; elsewhere
/// `f32::mul_add` is a slow library call (still correct, which the tests rely on).
pub struct Fused;

impl MulAdd for Fused {
    #[inline(always)]
    fn mul_add(acc: f32, a: f32, b: f32) -> f32 {
        a.mul_add(b, acc)
    }
}

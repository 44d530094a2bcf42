//! How the kernels multiply-add, chosen at compile time per build of a kernel:
//! `acc + a * b` rounded twice ([`Plain`], the portable build) or once ([`Fused`], the
//! AVX2+FMA build, where `mul_add` is one instruction), and [`run`], which picks the build the
//! running CPU supports. The scorer's forward pass and the model crate's fused training ops
//! are both written once over [`MulAdd`] and dispatched here, so the one `unsafe` call that
//! enters an AVX2 build lives in one place.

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

/// A computation written once over [`MulAdd`]. Its `run`, and everything `run` calls, must be
/// `#[inline(always)]`: that is what compiles the body into the AVX2+FMA caller of [`run`]
/// (a function that is not inlined there keeps the portable instruction set).
pub trait Kernel {
    /// What the kernel returns.
    type Output;
    /// The computation, with multiply-adds `M`.
    fn run<M: MulAdd>(self) -> Self::Output;
}

/// Whether this CPU runs the AVX2+FMA build (x86-64 with both features).
pub fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Runs `kernel` in its AVX2+FMA build where `vectorized` is asked for and the CPU has both
/// features, in its portable build otherwise (the two agree within f32 rounding).
#[inline]
pub fn run<K: Kernel>(kernel: K, vectorized: bool) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    if vectorized && has_avx2_fma() {
        // SAFETY: `has_avx2_fma` has just reported (through `is_x86_feature_detected!`) that
        // the running CPU supports AVX2 and FMA, the one precondition for calling a function
        // compiled with `#[target_feature(enable = "avx2,fma")]`.
        #[allow(unsafe_code)]
        return unsafe { run_avx2_fma(kernel) };
    }
    let _ = vectorized;
    kernel.run::<Plain>()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn run_avx2_fma<K: Kernel>(kernel: K) -> K::Output {
    kernel.run::<Fused>()
}

//! The plumbing every custom op of chi-nn shares, public so that other crates can write
//! their own: the element types the kernels run on ([`Real`]: f32 and f64), the
//! f32/f64 dispatch of a kernel body over candle's CPU storages ([`unary!`], [`binary!`],
//! [`ternary!`]), contiguous views of a storage and the shape checks with errors that name
//! the op.

use std::ops::{Add, AddAssign, Div, Mul, Sub};

use candle_core::{Layout, Result, Shape, Tensor};

/// Element types the kernels run on (f32 and f64).
pub trait Real:
    Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + AddAssign
{
    /// Zero.
    const ZERO: Self;
    /// The nearest value of this type.
    fn from_f64(v: f64) -> Self;
    /// `e^self` ([`crate::fast_math::exp`] for f32).
    fn exp(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// The error function ([`crate::fast_math::erf`] for f32).
    fn erf(self) -> Self;
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn exp(self) -> Self {
        crate::fast_math::exp(self)
    }
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn erf(self) -> Self {
        crate::fast_math::erf(self)
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    fn from_f64(v: f64) -> Self {
        v
    }
    fn exp(self) -> Self {
        f64::exp(self)
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn erf(self) -> Self {
        candle_core::cpu::erf::erf_f64(self)
    }
}

/// The contiguous elements of a custom op's storage `v` under `layout`, or an error naming
/// the op (shared by every custom op of chi's crates).
pub fn contiguous_elements<'a, T>(v: &'a [T], layout: &Layout, op: &str) -> Result<&'a [T]> {
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&v[start..end]),
        None => candle_core::bail!("{op}: input must be contiguous"),
    }
}

/// Length of the last dimension (the row length of the kernels).
pub(crate) fn row_len(layout: &Layout, op: &str) -> Result<usize> {
    match layout.dims().last() {
        Some(&d) if d > 0 => Ok(d),
        _ => candle_core::bail!("{op}: need a non-empty last dimension"),
    }
}

/// Defines a kernel entry point `$name` that runs `$body` (an `#[inline(always)]` function
/// of the same signature) compiled for AVX-512, for AVX2 with FMA and for SSE4.1 besides the
/// portable x86-64 (SSE2) build, the widest the CPU has chosen at run time by
/// [`multiversion`](https://docs.rs/multiversion) (elsewhere the portable build runs). The
/// kernels' loops are written to vectorise, so this widens them from SSE2's 4 f32 lanes to 8
/// or 16. Rust never fuses a multiply and an add by itself and the reductions keep their order,
/// so every target computes the same bits.
#[macro_export]
macro_rules! simd_kernel {
    ($(#[$doc:meta])* $vis:vis fn $name:ident $(<$t:ident: $bound:path>)?($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? = $body:path;) => {
        $(#[$doc])*
        #[multiversion::multiversion(targets(
            "x86_64+avx512f+avx512bw+avx512dq+avx512vl+avx2+avx+fma+bmi1+bmi2+lzcnt+popcnt+sse4.2+sse4.1+ssse3+sse3",
            "x86_64+avx2+avx+fma+bmi1+bmi2+lzcnt+popcnt+sse4.2+sse4.1+ssse3+sse3",
            "x86_64+sse4.1+ssse3+sse3"
        ))]
        $vis fn $name $(<$t: $bound>)?($($arg: $ty),*) $(-> $ret)? {
            $body($($arg),*)
        }
    };
}

/// Applies a kernel to one f32 or f64 storage: `$body` (a `Vec` of the input's float type,
/// written once for both types) becomes the output storage. Shared by chi's custom ops.
#[macro_export]
macro_rules! unary {
    ($op:expr, $s:expr, $l:expr, |$x:ident| $body:expr) => {
        match $s {
            candle_core::CpuStorage::F32(v) => {
                let $x = $crate::dispatch::contiguous_elements(v, $l, $op)?;
                candle_core::CpuStorage::F32($body)
            }
            candle_core::CpuStorage::F64(v) => {
                let $x = $crate::dispatch::contiguous_elements(v, $l, $op)?;
                candle_core::CpuStorage::F64($body)
            }
            _ => candle_core::bail!("{}: f32 or f64 input needed", $op),
        }
    };
}

/// Applies a kernel to two storages of the same float dtype.
#[macro_export]
macro_rules! binary {
    ($op:expr, ($s1:expr, $l1:expr), ($s2:expr, $l2:expr), |$a:ident, $b:ident| $body:expr) => {
        match ($s1, $s2) {
            (candle_core::CpuStorage::F32(a), candle_core::CpuStorage::F32(b)) => {
                let ($a, $b) = (
                    $crate::dispatch::contiguous_elements(a, $l1, $op)?,
                    $crate::dispatch::contiguous_elements(b, $l2, $op)?,
                );
                candle_core::CpuStorage::F32($body)
            }
            (candle_core::CpuStorage::F64(a), candle_core::CpuStorage::F64(b)) => {
                let ($a, $b) = (
                    $crate::dispatch::contiguous_elements(a, $l1, $op)?,
                    $crate::dispatch::contiguous_elements(b, $l2, $op)?,
                );
                candle_core::CpuStorage::F64($body)
            }
            _ => candle_core::bail!("{}: inputs need one float dtype (f32 or f64)", $op),
        }
    };
}

/// Applies a kernel to three storages of the same float dtype.
#[macro_export]
macro_rules! ternary {
    ($op:expr, ($s1:expr, $l1:expr), ($s2:expr, $l2:expr), ($s3:expr, $l3:expr), |$a:ident, $b:ident, $c:ident| $body:expr) => {
        match ($s1, $s2, $s3) {
            (
                candle_core::CpuStorage::F32(a),
                candle_core::CpuStorage::F32(b),
                candle_core::CpuStorage::F32(c),
            ) => {
                let ($a, $b, $c) = (
                    $crate::dispatch::contiguous_elements(a, $l1, $op)?,
                    $crate::dispatch::contiguous_elements(b, $l2, $op)?,
                    $crate::dispatch::contiguous_elements(c, $l3, $op)?,
                );
                candle_core::CpuStorage::F32($body)
            }
            (
                candle_core::CpuStorage::F64(a),
                candle_core::CpuStorage::F64(b),
                candle_core::CpuStorage::F64(c),
            ) => {
                let ($a, $b, $c) = (
                    $crate::dispatch::contiguous_elements(a, $l1, $op)?,
                    $crate::dispatch::contiguous_elements(b, $l2, $op)?,
                    $crate::dispatch::contiguous_elements(c, $l3, $op)?,
                );
                candle_core::CpuStorage::F64($body)
            }
            _ => candle_core::bail!("{}: inputs need one float dtype (f32 or f64)", $op),
        }
    };
}

pub use crate::{binary, ternary, unary};

/// Errors unless the parameter `what` of `op` (layout `p`) is a vector of `len` elements, the
/// length that the input of layout `x` asks for.
pub(crate) fn check_vector(op: &str, what: &str, p: &Layout, len: usize, x: &Layout) -> Result<()> {
    if p.dims() != [len] {
        candle_core::bail!(
            "{op}: {what} {:?} must be ({len},) for input {:?}",
            p.dims(),
            x.dims()
        );
    }
    Ok(())
}

pub(crate) fn check_same_shape(op: &str, a: &Layout, b: &Layout) -> Result<()> {
    if a.dims() != b.dims() {
        candle_core::bail!("{op}: shapes {:?} and {:?} differ", a.dims(), b.dims());
    }
    Ok(())
}

/// Splits the output of a backward op that packs the gradients of several inputs one after
/// another (a flat vector) into one gradient per input, shaped like it; `None` for an input
/// that tracks no gradient (data, a detached tensor), which candle would otherwise store as a
/// zero tensor plus this one.
pub fn unpack_gradients(packed: &Tensor, like: &[&Tensor]) -> Result<Vec<Option<Tensor>>> {
    let mut start = 0;
    like.iter()
        .map(|t| {
            let n = t.elem_count();
            let g = t
                .track_op()
                .then(|| packed.narrow(0, start, n)?.reshape(t.dims()))
                .transpose()?;
            start += n;
            Ok(g)
        })
        .collect()
}

/// [`unpack_gradients`] for a backward op that packs the gradients of the `wanted` inputs only:
/// one gradient per input of `inputs`, `None` for those not wanted.
pub fn unpack_wanted(
    packed: &Tensor,
    inputs: &[&Tensor],
    wanted: &[bool],
) -> Result<Vec<Option<Tensor>>> {
    let like: Vec<&Tensor> = inputs
        .iter()
        .zip(wanted)
        .filter_map(|(t, &w)| w.then_some(*t))
        .collect();
    let mut grads = unpack_gradients(packed, &like)?.into_iter();
    Ok(wanted
        .iter()
        .map(|&w| if w { grads.next().flatten() } else { None })
        .collect())
}

/// The shape of a packed backward output: the element counts of the wanted gradients of
/// `parts` (`(wanted, elements)`), one after another.
pub fn packed_shape(parts: &[(bool, usize)]) -> Shape {
    Shape::from(
        parts
            .iter()
            .filter(|(w, _)| *w)
            .map(|(_, n)| n)
            .sum::<usize>(),
    )
}

/// The gradients of a two-input op from its backward op, which `bwd` makes for the inputs
/// that track a gradient (`[x wanted, y wanted]`) and which maps `(x, y, output gradient)` to
/// the wanted inputs' gradients packed one after another; `None` for the others (data, a
/// detached tensor), which then cost nothing.
pub fn packed_backward2<B: candle_core::CustomOp3>(
    x: &Tensor,
    y: &Tensor,
    grad: &Tensor,
    bwd: impl FnOnce([bool; 2]) -> B,
) -> Result<(Option<Tensor>, Option<Tensor>)> {
    let wanted = [x.track_op(), y.track_op()];
    if wanted == [false, false] {
        return Ok((None, None));
    }
    let packed =
        x.contiguous()?
            .apply_op3_no_bwd(&y.contiguous()?, &grad.contiguous()?, &bwd(wanted))?;
    let mut grads = unpack_wanted(&packed, &[x, y], &wanted)?.into_iter();
    Ok((grads.next().flatten(), grads.next().flatten()))
}

/// `grad` where `input` tracks a gradient, else `None` (see [`unpack_gradients`]).
pub fn if_tracked(input: &Tensor, grad: impl FnOnce() -> Result<Tensor>) -> Result<Option<Tensor>> {
    input.track_op().then(grad).transpose()
}

/// Deterministic values in [-4, 4) (a 64-bit LCG) for the kernels' tests.
#[cfg(test)]
pub(crate) fn test_values(n: usize, seed: u64) -> Vec<f32> {
    let mut state = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
    (0..n)
        .map(|_| {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((state >> 40) as f32 / (1u64 << 24) as f32) * 8.0 - 4.0
        })
        .collect()
}

/// The bits of a kernel's f32 results, for comparing the dispatched and the portable build.
#[cfg(test)]
pub(crate) fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

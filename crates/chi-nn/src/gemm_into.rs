//! A safe row-major front end to the `gemm` crate (the kernel behind candle's CPU matmul) for
//! fused kernels that multiply into their own buffers: no zero-filled output, no graph node,
//! and `dst += a b` accumulation for free.

use candle_core::{Result, WithDType};

/// A matrix view: `rows x cols` elements of `data` at `(r, c) -> r row_stride + c col_stride`.
#[derive(Clone, Copy)]
pub struct MatRef<'a, T> {
    data: &'a [T],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a, T> MatRef<'a, T> {
    /// The row-major `rows x cols` matrix at the start of `data`; an error if `data` is short.
    pub fn new(data: &'a [T], rows: usize, cols: usize) -> Result<Self> {
        Self::strided(data, rows, cols, cols)
    }

    /// `rows x cols` elements of `data` with rows `row_stride` apart (a column block of a
    /// wider row-major matrix); an error if `data` is short.
    pub fn strided(data: &'a [T], rows: usize, cols: usize, row_stride: usize) -> Result<Self> {
        check_extent(data.len(), rows, cols, row_stride)?;
        Ok(Self {
            data,
            rows,
            cols,
            row_stride,
            col_stride: 1,
        })
    }

    /// The transpose (a view, no copy).
    pub fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
            ..self
        }
    }
}

/// An error unless `rows x cols` elements with rows `row_stride` apart fit in `len`.
fn check_extent(len: usize, rows: usize, cols: usize, row_stride: usize) -> Result<()> {
    let needed = if rows == 0 || cols == 0 {
        0
    } else {
        (rows - 1) * row_stride + cols
    };
    if cols > row_stride.max(1) && rows > 1 || needed > len {
        candle_core::bail!(
            "matrix {rows}x{cols} with row stride {row_stride} needs {needed} elements, has {len}"
        );
    }
    Ok(())
}

/// A mutable row-major matrix view: `rows x cols` elements of `data`, rows `row_stride` apart.
pub struct MatMut<'a, T> {
    data: &'a mut [T],
    rows: usize,
    cols: usize,
    row_stride: usize,
}

impl<'a, T> MatMut<'a, T> {
    /// `rows x cols` elements of `data` with rows `row_stride` apart; an error if short.
    pub fn strided(data: &'a mut [T], rows: usize, cols: usize, row_stride: usize) -> Result<Self> {
        check_extent(data.len(), rows, cols, row_stride)?;
        Ok(Self {
            data,
            rows,
            cols,
            row_stride,
        })
    }
}

/// `dst = a b` (or `dst += a b` with `accumulate`) for row-major contiguous `dst`
/// `(a.rows, b.cols)`, on candle's thread count. An error on mismatched shapes.
pub fn matmul_into<T: WithDType>(
    dst: &mut [T],
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
    accumulate: bool,
) -> Result<()> {
    let (rows, cols) = (a.rows, b.cols);
    if dst.len() != rows * cols {
        candle_core::bail!(
            "matmul_into: {rows}x{cols} product into {} elements",
            dst.len()
        );
    }
    matmul_into_view(
        MatMut::strided(dst, rows, cols, cols)?,
        a,
        b,
        T::one(),
        accumulate,
    )
}

/// candle's thread count: `RAYON_NUM_THREADS` when set, else candle's default. That default
/// is computed once here (candle itself reads `/proc/cpuinfo` again at every matmul, and the
/// fused kernels call the GEMM once per block).
fn thread_count() -> usize {
    static DEFAULT: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| *DEFAULT.get_or_init(candle_core::utils::get_num_threads))
}

/// `dst = scale a b` (or `dst += scale a b` with `accumulate`) into a strided view.
pub fn matmul_into_view<T: WithDType>(
    dst: MatMut<'_, T>,
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
    scale: T,
    accumulate: bool,
) -> Result<()> {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if b.rows != k || dst.rows != m || dst.cols != n {
        candle_core::bail!(
            "matmul_into: ({m}x{k}) x ({}x{n}) into {}x{}",
            b.rows,
            dst.rows,
            dst.cols
        );
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                dst.data[r * dst.row_stride..][..n].fill(T::zero());
            }
        }
        return Ok(());
    }
    let threads = thread_count();
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: every index the kernel touches, (r, c) -> r rs + c cs with r < rows and c < cols,
    // lies inside the slice it belongs to: `check_extent` checked (rows - 1) rs + cols
    // elements for each view with unit column stride (rows not overlapping), a transpose
    // reads the same elements, and `dst` is a `&mut` borrow, so it aliases neither `a` nor
    // `b`. The kernel reads `dst` only when `accumulate` (read_dst) is set.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.data.as_mut_ptr(),
            1,
            dst.row_stride as isize,
            accumulate,
            a.data.as_ptr(),
            a.col_stride as isize,
            a.row_stride as isize,
            b.data.as_ptr(),
            b.col_stride as isize,
            b.row_stride as isize,
            T::one(),
            scale,
            false,
            false,
            false,
            parallelism,
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn products_and_transposes_match_hand_values() {
        // a = [[1, 2, 3], [4, 5, 6]], b = [[1, 0], [0, 1], [1, 1]]
        let a = [1f64, 2.0, 3.0, 4.0, 5.0, 6.0];
        let b = [1f64, 0.0, 0.0, 1.0, 1.0, 1.0];
        let mut ab = [0f64; 4];
        let (am, bm) = (
            MatRef::new(&a, 2, 3).unwrap(),
            MatRef::new(&b, 3, 2).unwrap(),
        );
        matmul_into(&mut ab, am, bm, false).unwrap();
        assert_eq!(ab, [4.0, 5.0, 10.0, 11.0]);
        // accumulate: (a b) + a b
        matmul_into(&mut ab, am, bm, true).unwrap();
        assert_eq!(ab, [8.0, 10.0, 20.0, 22.0]);
        // a^T a is 3x3: (1 4; 2 5; 3 6) (1 2 3; 4 5 6)
        let mut ata = [0f64; 9];
        matmul_into(&mut ata, am.t(), am, false).unwrap();
        assert_eq!(ata, [17.0, 22.0, 27.0, 22.0, 29.0, 36.0, 27.0, 36.0, 45.0]);
        // strided: columns 1..3 of a as a 2x2 block, scaled by 2, into a 2x2 block of a
        // 2x3 destination (column 0 untouched)
        let block = MatRef::strided(&a[1..], 2, 2, 3).unwrap();
        let mut wide = [-1f64; 6];
        let dst = MatMut::strided(&mut wide[1..], 2, 2, 3).unwrap();
        matmul_into_view(dst, block, block.t(), 2.0, false).unwrap();
        // (2 3; 5 6)(2 5; 3 6) = (13 28; 28 61)
        assert_eq!(wide, [-1.0, 26.0, 56.0, -1.0, 56.0, 122.0]);
        assert!(MatRef::strided(&a[2..], 2, 2, 3).is_err());
        // shape errors are errors, not out-of-bounds reads
        assert!(MatRef::new(&a, 3, 3).is_err());
        assert!(matmul_into(&mut ab, am, am, false).is_err());
        assert!(matmul_into(&mut ata[..4], am.t(), am, false).is_err());
    }
}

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
        if data.len() < rows * cols {
            candle_core::bail!(
                "matrix {rows}x{cols} needs {} elements, has {}",
                rows * cols,
                data.len()
            );
        }
        Ok(Self {
            data,
            rows,
            cols,
            row_stride: cols,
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

/// `dst = a b` (or `dst += a b` with `accumulate`) for row-major contiguous `dst`
/// `(a.rows, b.cols)`, on candle's thread count. An error on mismatched shapes.
pub fn matmul_into<T: WithDType>(
    dst: &mut [T],
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
    accumulate: bool,
) -> Result<()> {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if b.rows != k || dst.len() != m * n {
        candle_core::bail!(
            "matmul_into: ({m}x{k}) x ({}x{n}) into {} elements",
            b.rows,
            dst.len()
        );
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        if !accumulate {
            dst.fill(T::zero());
        }
        return Ok(());
    }
    let threads = candle_core::utils::get_num_threads();
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: every index the kernel touches, (r, c) -> r rs + c cs with r < rows and c < cols,
    // lies inside the slice it belongs to: `MatRef::new` checked rows x cols elements for the
    // row-major view, a transpose reads the same elements, and `dst` holds m x n. The kernel
    // reads `dst` only when `accumulate` (read_dst) is set, and `dst` does not alias `a`, `b`
    // (a `&mut` borrow).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            a.col_stride as isize,
            a.row_stride as isize,
            b.data.as_ptr(),
            b.col_stride as isize,
            b.row_stride as isize,
            T::one(),
            T::one(),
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
        // shape errors are errors, not out-of-bounds reads
        assert!(MatRef::new(&a, 3, 3).is_err());
        assert!(matmul_into(&mut ab, am, am, false).is_err());
        assert!(matmul_into(&mut ata[..4], am.t(), am, false).is_err());
    }
}

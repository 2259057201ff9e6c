//! 2-D convolution as im2col + matmul. Candle's CPU `conv2d` backward is about 10x its
//! forward; here the unfold is one fused kernel on the CPU ([`Im2Col`]: one pass forward, one
//! scatter pass backward) and, on other devices, `narrow`/`index_select`/`stack`
//! ([`im2col_composed`]); the product is a matmul. Very large unfold buffers fall back to
//! candle's conv.

use candle_core::{CpuStorage, CustomOp1, Layout, Module, Result, Shape, Tensor, WithDType};
use candle_nn::{Init, VarBuilder};

use crate::fused::{contiguous_elements, detached_values};

/// Largest im2col buffer (elements) before falling back to `Tensor::conv2d` (256 MiB of f32).
const MAX_UNFOLD: usize = 64 << 20;

/// Rows `start, start + stride, ...` (`len` of them) of dimension `dim`.
fn strided(x: &Tensor, dim: usize, start: usize, len: usize, stride: usize) -> Result<Tensor> {
    if stride == 1 {
        return x.narrow(dim, start, len);
    }
    let idx: Vec<u32> = (0..len).map(|i| (start + stride * i) as u32).collect();
    x.index_select(&Tensor::new(idx, x.device())?, dim)
}

/// Convolution of NCHW `x` with kernel `(O, C, kh, kw)`, zero padding `padding`, no groups
/// or dilation. Same result as `x.conv2d(w, padding, stride, 1, 1)`.
pub fn conv2d(x: &Tensor, w: &Tensor, stride: usize, padding: usize) -> Result<Tensor> {
    let (n, c, h, wd) = x.dims4()?;
    let (o, ci, kh, kw) = w.dims4()?;
    if ci != c {
        candle_core::bail!("conv2d: input has {c} channels, kernel expects {ci}");
    }
    if stride == 0 || h + 2 * padding < kh || wd + 2 * padding < kw {
        candle_core::bail!(
            "conv2d: {h}x{wd} input too small for a {kh}x{kw} kernel (stride {stride})"
        );
    }
    let ho = (h + 2 * padding - kh) / stride + 1;
    let wo = (wd + 2 * padding - kw) / stride + 1;
    if n * c * kh * kw * ho * wo > MAX_UNFOLD {
        return x.conv2d(w, padding, stride, 1, 1);
    }
    let unfold = Im2Col {
        kh,
        kw,
        stride,
        padding,
    };
    let cols = if x.device().is_cpu() {
        x.contiguous()?.apply_op1(unfold)?
    } else {
        im2col_composed(x, unfold)?
    };
    w.reshape((o, c * kh * kw))?
        .broadcast_matmul(&cols)?
        .reshape((n, o, ho, wo))
}

/// The unfold of a `kh x kw` convolution with `stride` and zero `padding`: NCHW `x` to
/// `(N, C kh kw, Ho Wo)`, row `(c kh + dy) kw + dx`, column `oy Wo + ox` holding
/// `x[c, oy stride + dy - padding, ox stride + dx - padding]` (0 outside the image).
#[derive(Debug, Clone, Copy)]
pub struct Im2Col {
    /// Kernel rows.
    pub kh: usize,
    /// Kernel columns.
    pub kw: usize,
    /// Stride in both directions.
    pub stride: usize,
    /// Zero padding on every side.
    pub padding: usize,
}

impl Im2Col {
    /// Output size `(Ho, Wo)` of an `h x w` input.
    fn out_size(&self, h: usize, w: usize) -> (usize, usize) {
        (
            (h + 2 * self.padding - self.kh) / self.stride + 1,
            (w + 2 * self.padding - self.kw) / self.stride + 1,
        )
    }

    /// Calls `f(column index, input index)` for every in-image tap of one `(h, w)` plane, for
    /// each unfold row `(dy, dx)` in order (column indices relative to the row).
    fn for_each_tap(&self, h: usize, w: usize, mut f: impl FnMut(usize, usize, usize)) {
        let (ho, wo) = self.out_size(h, w);
        for dy in 0..self.kh {
            for dx in 0..self.kw {
                let row = dy * self.kw + dx;
                for oy in 0..ho {
                    let iy = (oy * self.stride + dy) as isize - self.padding as isize;
                    if iy < 0 || iy >= h as isize {
                        continue;
                    }
                    for ox in 0..wo {
                        let ix = (ox * self.stride + dx) as isize - self.padding as isize;
                        if ix >= 0 && ix < w as isize {
                            f(row, oy * wo + ox, iy as usize * w + ix as usize);
                        }
                    }
                }
            }
        }
    }

    fn unfold<T: WithDType>(&self, x: &[T], (n, c, h, w): (usize, usize, usize, usize)) -> Vec<T> {
        let (ho, wo) = self.out_size(h, w);
        let (taps, cols) = (self.kh * self.kw, ho * wo);
        let mut out = vec![T::zero(); n * c * taps * cols];
        for (plane, src) in x.chunks_exact(h * w).enumerate() {
            let dst = &mut out[plane * taps * cols..][..taps * cols];
            self.for_each_tap(h, w, |row, col, i| dst[row * cols + col] = src[i]);
        }
        out
    }

    fn fold<T: WithDType>(&self, g: &[T], (n, c, h, w): (usize, usize, usize, usize)) -> Vec<T> {
        let (ho, wo) = self.out_size(h, w);
        let (taps, cols) = (self.kh * self.kw, ho * wo);
        let mut out = vec![T::zero(); n * c * h * w];
        for (plane, dst) in out.chunks_exact_mut(h * w).enumerate() {
            let src = &g[plane * taps * cols..][..taps * cols];
            self.for_each_tap(h, w, |row, col, i| dst[i] += src[row * cols + col]);
        }
        out
    }
}

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let dims = match l.dims() {
            &[n, c, h, w] if h + 2 * self.padding >= self.kh && w + 2 * self.padding >= self.kw => {
                (n, c, h, w)
            }
            other => candle_core::bail!("im2col: input {other:?} is not NCHW or too small"),
        };
        let out = match s {
            CpuStorage::F32(v) => {
                CpuStorage::F32(self.unfold(contiguous_elements(v, l, self.name())?, dims))
            }
            CpuStorage::F64(v) => {
                CpuStorage::F64(self.unfold(contiguous_elements(v, l, self.name())?, dims))
            }
            _ => candle_core::bail!("im2col: f32 or f64 input needed"),
        };
        let (n, c, h, w) = dims;
        let (ho, wo) = self.out_size(h, w);
        Ok((out, Shape::from((n, c * self.kh * self.kw, ho * wo))))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let dims = x.dims4()?;
        let grad = grad.detach().contiguous()?;
        let dx = match x.dtype() {
            candle_core::DType::F32 => Tensor::from_vec(
                self.fold(&detached_values::<f32>(&grad)?, dims),
                dims,
                x.device(),
            )?,
            candle_core::DType::F64 => Tensor::from_vec(
                self.fold(&detached_values::<f64>(&grad)?, dims),
                dims,
                x.device(),
            )?,
            other => candle_core::bail!("im2col: unsupported dtype {other:?}"),
        };
        Ok(Some(dx))
    }
}

/// [`Im2Col`] from candle's basic ops (any device): zero padding, strided `narrow` /
/// `index_select` per tap, `stack`.
pub fn im2col_composed(x: &Tensor, u: Im2Col) -> Result<Tensor> {
    let (n, c, h, wd) = x.dims4()?;
    let (ho, wo) = u.out_size(h, wd);
    let xp = if u.padding > 0 {
        x.pad_with_zeros(2, u.padding, u.padding)?
            .pad_with_zeros(3, u.padding, u.padding)?
    } else {
        x.clone()
    };
    let mut taps = Vec::with_capacity(u.kh * u.kw);
    for dy in 0..u.kh {
        let rows = strided(&xp, 2, dy, ho, u.stride)?;
        for dx in 0..u.kw {
            taps.push(strided(&rows, 3, dx, wo, u.stride)?);
        }
    }
    let cols = if taps.len() == 1 {
        taps.remove(0)
    } else {
        Tensor::stack(&taps, 2)?
    };
    cols.reshape((n, c * u.kh * u.kw, ho * wo))
}

/// PyTorch's default for a conv with `c_in` inputs and `k x k` kernels: uniform in `±1 / sqrt(c_in k k)`.
fn fan_in_uniform(c_in: usize, k: usize) -> Init {
    let bound = 1.0 / ((c_in * k * k) as f64).sqrt();
    Init::Uniform {
        lo: -bound,
        up: bound,
    }
}

/// A convolution layer (`weight` `(O, C, k, k)`, optional `bias`) with padding `k / 2`,
/// initialised like PyTorch's `nn.Conv2d` (the official code's): weight and bias uniform in
/// `±1 / sqrt(C k k)`. (`candle_nn::conv2d`'s Kaiming normal, `sqrt(2 / (C k k))`, is 2.4x
/// wider: through the decoder's residual units it drove the depth head's sigmoid into
/// saturation at initialisation, logits ~100, and training could not start.)
#[derive(Debug, Clone)]
pub struct Conv {
    weight: Tensor,
    bias: Option<Tensor>,
    stride: usize,
}

impl Conv {
    /// Creates the parameters under `vb` (`weight`, and `bias` when `bias` is true).
    pub fn new(
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        bias: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        let init = fan_in_uniform(c_in, k);
        Self::with_bias_init(c_in, c_out, k, stride, bias.then_some(init), vb)
    }

    /// Like [`Conv::new`], with the bias (if any) initialised by `bias`.
    pub fn with_bias_init(
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        bias: Option<Init>,
        vb: VarBuilder,
    ) -> Result<Self> {
        let weight = vb.get_with_hints((c_out, c_in, k, k), "weight", fan_in_uniform(c_in, k))?;
        let bias = bias
            .map(|init| vb.get_with_hints(c_out, "bias", init))
            .transpose()?;
        Ok(Self {
            weight,
            bias,
            stride,
        })
    }

    /// The kernel.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// Convolves with an explicit kernel of this layer's shape (e.g. a standardised one).
    pub fn forward_with(&self, x: &Tensor, weight: &Tensor) -> Result<Tensor> {
        let y = conv2d(x, weight, self.stride, weight.dim(2)? / 2)?;
        match &self.bias {
            Some(b) => crate::channel_ops::add_bias(&y, b, 1),
            None => Ok(y),
        }
    }
}

impl Module for Conv {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_with(x, &self.weight)
    }
}

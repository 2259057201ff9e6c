//! 2-D convolution as im2col + matmul. Candle's CPU `conv2d` backward is about 10x its
//! forward; here the unfold is one fused kernel on the CPU ([`Im2Col`]: one pass forward, one
//! scatter pass backward) and, on other devices, `narrow`/`index_select`/`stack`
//! ([`im2col_composed`]); the product is a matmul. Very large unfold buffers fall back to
//! candle's conv.

use candle_core::{CpuStorage, CustomOp1, Layout, Module, Result, Shape, Tensor, WithDType};
use candle_nn::{Init, VarBuilder};

use crate::fused::contiguous_elements;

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

    /// Calls `f(row, column, input, len)` for every run of in-image taps of one `(h, w)`
    /// plane: unfold row `row = dy kw + dx`, columns `column..column + len` (relative to the
    /// row) reading inputs `input, input + stride, ...`. Runs come row by row, in order.
    fn for_each_run(&self, h: usize, w: usize, mut f: impl FnMut(usize, usize, usize, usize)) {
        let (ho, wo) = self.out_size(h, w);
        let (s, p) = (self.stride, self.padding);
        for dy in 0..self.kh {
            for dx in 0..self.kw {
                // ix = ox s + dx - p must lie in 0..w
                let ox_lo = p.saturating_sub(dx).div_ceil(s);
                let ox_hi = ((w + p).saturating_sub(dx + 1) / s + 1).min(wo);
                if ox_lo >= ox_hi || w + p < dx + 1 {
                    continue;
                }
                for oy in 0..ho {
                    let iy = oy * s + dy;
                    if iy < p || iy - p >= h {
                        continue;
                    }
                    let input = (iy - p) * w + ox_lo * s + dx - p;
                    f(dy * self.kw + dx, oy * wo + ox_lo, input, ox_hi - ox_lo);
                }
            }
        }
    }

    fn unfold<T: WithDType>(&self, x: &[T], (n, c, h, w): (usize, usize, usize, usize)) -> Vec<T> {
        let (ho, wo) = self.out_size(h, w);
        let (taps, cols, s) = (self.kh * self.kw, ho * wo, self.stride);
        let mut out = vec![T::zero(); n * c * taps * cols];
        for (plane, src) in x.chunks_exact(h * w).enumerate() {
            let dst = &mut out[plane * taps * cols..][..taps * cols];
            self.for_each_run(h, w, |row, col, i, len| {
                let d = &mut dst[row * cols + col..][..len];
                if s == 1 {
                    d.copy_from_slice(&src[i..i + len]);
                } else {
                    d.iter_mut()
                        .zip(src[i..].iter().step_by(s))
                        .for_each(|(d, &v)| *d = v);
                }
            });
        }
        out
    }

    fn fold<T: WithDType>(&self, g: &[T], (n, c, h, w): (usize, usize, usize, usize)) -> Vec<T> {
        let (ho, wo) = self.out_size(h, w);
        let (taps, cols, s) = (self.kh * self.kw, ho * wo, self.stride);
        let mut out = vec![T::zero(); n * c * h * w];
        for (plane, dst) in out.chunks_exact_mut(h * w).enumerate() {
            let src = &g[plane * taps * cols..][..taps * cols];
            self.for_each_run(h, w, |row, col, i, len| {
                let g = &src[row * cols + col..][..len];
                dst[i..]
                    .iter_mut()
                    .step_by(s)
                    .zip(g)
                    .for_each(|(d, &v)| *d += v);
            });
        }
        out
    }

    /// Input dims `(N, C, H, W)` of a contiguous NCHW layout, or an error.
    fn input_dims(&self, l: &Layout) -> Result<(usize, usize, usize, usize)> {
        match l.dims() {
            &[n, c, h, w] if h + 2 * self.padding >= self.kh && w + 2 * self.padding >= self.kw => {
                Ok((n, c, h, w))
            }
            other => candle_core::bail!("im2col: input {other:?} is not NCHW or too small"),
        }
    }
}

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let dims = self.input_dims(l)?;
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
        let fold = Col2Im {
            unfold: *self,
            dims: x.dims4()?,
        };
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&fold)?))
    }
}

/// The backward of [`Im2Col`] (forward-only): columns `(N, C kh kw, Ho Wo)` summed back into
/// the NCHW input of `dims`.
struct Col2Im {
    unfold: Im2Col,
    dims: (usize, usize, usize, usize),
}

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "col2im"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = self.dims;
        let u = &self.unfold;
        let (ho, wo) = u.out_size(h, w);
        if l.dims() != [n, c * u.kh * u.kw, ho * wo] {
            candle_core::bail!(
                "col2im: columns {:?} do not fit input {:?}",
                l.dims(),
                self.dims
            );
        }
        let out = match s {
            CpuStorage::F32(g) => {
                CpuStorage::F32(u.fold(contiguous_elements(g, l, self.name())?, self.dims))
            }
            CpuStorage::F64(g) => {
                CpuStorage::F64(u.fold(contiguous_elements(g, l, self.name())?, self.dims))
            }
            _ => candle_core::bail!("col2im: f32 or f64 columns needed"),
        };
        Ok((out, Shape::from(self.dims)))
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

//! 2-D convolution as im2col + matmul. Candle's CPU `conv2d` backward is about 10x its
//! forward; this formulation is built from `narrow`/`index_select`/`stack`/`matmul`, whose
//! backward is about 2-3x the forward. Very large unfold buffers fall back to candle's conv.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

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
    let xp = if padding > 0 {
        x.pad_with_zeros(2, padding, padding)?
            .pad_with_zeros(3, padding, padding)?
    } else {
        x.clone()
    };
    let mut taps = Vec::with_capacity(kh * kw);
    for dy in 0..kh {
        let rows = strided(&xp, 2, dy, ho, stride)?;
        for dx in 0..kw {
            taps.push(strided(&rows, 3, dx, wo, stride)?);
        }
    }
    let cols = if taps.len() == 1 {
        taps.remove(0)
    } else {
        Tensor::stack(&taps, 2)?
    };
    let cols = cols.reshape((n, c * kh * kw, ho * wo))?;
    w.reshape((o, c * kh * kw))?
        .broadcast_matmul(&cols)?
        .reshape((n, o, ho, wo))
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
            Some(b) => y.broadcast_add(&b.reshape((1, (), 1, 1))?),
            None => Ok(y),
        }
    }
}

impl Module for Conv {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_with(x, &self.weight)
    }
}

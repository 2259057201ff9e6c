//! The candle custom-op plumbing shared by chi's fused CPU layers `y = f(x, W) + b` with an
//! optional bias `(O,)` for a weight `W` `(O, ...)`: the linear layer
//! ([`crate::channel_ops::Linear`]) and the convolution ([`crate::conv::conv2d`]). A layer says
//! how to compute its output and its gradients; this module turns it into the two custom ops
//! (without and with the bias), checks the bias and dispatches on the float type.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor, WithDType};

use crate::dispatch::{binary, check_vector, ternary};

/// A fused layer with weight `W` `(O, ...)` and an optional bias `(O,)`.
pub(crate) trait BiasedLayer: Send + Sync + 'static {
    /// The op's name in errors.
    const NAME: &'static str;

    /// The output's shape for inputs of layouts `x` and `w` (an error if they do not fit).
    fn output_shape(&self, x: &Layout, w: &Layout) -> Result<Shape>;

    /// The output of contiguous `x` and `W` with their layouts, plus `b`.
    fn forward<T: WithDType>(
        &self,
        x: (&[T], &Layout),
        w: (&[T], &Layout),
        b: Option<&[T]>,
    ) -> Result<Vec<T>>;

    /// The input gradient (`None` where `x` tracks none: an input image), and `(O, K + 1)`:
    /// the weight gradient (`W` as `(O, K)`) with the bias gradient as its last column.
    fn gradients(&self, x: &Tensor, w: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Tensor)>;
}

/// `layer` on `x` with weight `w` and optional bias `b`, as a candle op with a backward.
pub(crate) fn apply<L: BiasedLayer>(
    layer: L,
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
) -> Result<Tensor> {
    let (x, w) = (x.contiguous()?, w.contiguous()?);
    match b {
        Some(b) => x.apply_op3(&w, &b.contiguous()?, Biased(layer)),
        None => x.apply_op2(&w, Unbiased(layer)),
    }
}

/// The op without a bias, `(x, W)`.
struct Unbiased<L>(L);

/// The op with a bias, `(x, W, b)`.
struct Biased<L>(L);

/// Runs `layer`'s forward on f32 or f64 storages, after checking that a bias is `(O,)`.
fn run<L: BiasedLayer>(
    layer: &L,
    x: (&CpuStorage, &Layout),
    w: (&CpuStorage, &Layout),
    b: Option<(&CpuStorage, &Layout)>,
) -> Result<(CpuStorage, Shape)> {
    let (op, xl, wl) = (L::NAME, x.1, w.1);
    let shape = layer.output_shape(xl, wl)?;
    let out = match b {
        None => binary!(op, (x.0, xl), (w.0, wl), |x, w| {
            layer.forward((x, xl), (w, wl), None)?
        }),
        Some((bs, bl)) => {
            let o = wl.dims().first().copied().unwrap_or(0);
            check_vector(op, "bias", bl, o, xl)?;
            ternary!(op, (x.0, xl), (w.0, wl), (bs, bl), |x, w, b| {
                layer.forward((x, xl), (w, wl), Some(b))?
            })
        }
    };
    Ok((out, shape))
}

/// The weight gradient (shaped like `w`) and the bias gradient out of the packed
/// `(O, K + 1)` of [`BiasedLayer::gradients`].
fn split_params(w: &Tensor, params: &Tensor) -> Result<(Tensor, Tensor)> {
    let k = w.elem_count() / w.dim(0)?;
    Ok((
        params.narrow(1, 0, k)?.reshape(w.dims())?,
        params.narrow(1, k, 1)?.squeeze(1)?,
    ))
}

impl<L: BiasedLayer> CustomOp2 for Unbiased<L> {
    fn name(&self) -> &'static str {
        L::NAME
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        run(&self.0, (s1, l1), (s2, l2), None)
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (dx, params) = self.0.gradients(x, w, grad)?;
        Ok((dx, Some(split_params(w, &params)?.0)))
    }
}

impl<L: BiasedLayer> CustomOp3 for Biased<L> {
    fn name(&self) -> &'static str {
        L::NAME
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        run(&self.0, (s1, l1), (s2, l2), Some((s3, l3)))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, params) = self.0.gradients(x, w, grad)?;
        let (dw, db) = split_params(w, &params)?;
        Ok((dx, Some(dw), Some(db)))
    }
}

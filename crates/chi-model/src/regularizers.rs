//! Regularisers of `U` (orthogonality) and `Lambda_i` (modified Hoyer), in the paper's and
//! the official code's forms.

use candle_core::{DType, Result, Tensor};
use serde::{Deserialize, Serialize};

use crate::model::ChiTransformer;

/// Added under the square root of the Frobenius norm so that its gradient stays finite at
/// an exactly orthogonal `U` (shifts `L_o` by at most `1e-6 / d^2`).
const NORM_EPS: f64 = 1e-12;

/// Which formulas to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegularizerForm {
    /// `L_o = ||U^T U - I||_F / d^2`, `L_Lambda = |prod_i |Lambda_i| - I|_1 / prod_i ||Lambda_i||_F`.
    Paper,
    /// `mse(U U^T, I)` and `mean smoothL1(|prod_i Lambda_i|, 1) / prod_i ||Lambda_i||`.
    Official,
}

/// Frobenius norm with [`NORM_EPS`].
fn frobenius(x: &Tensor) -> Result<Tensor> {
    (x.sqr()?.sum_all()? + NORM_EPS)?.sqrt()
}

/// `U^T U - I` (or `U U^T - I` when `transpose_first`).
fn gram_minus_identity(u: &Tensor, transpose_first: bool) -> Result<Tensor> {
    let d = u.dim(0)?;
    let gram = if transpose_first {
        u.t()?.matmul(u)?
    } else {
        u.matmul(&u.t()?)?
    };
    gram - Tensor::eye(d, DType::F32, u.device())?
}

/// Paper: `||U^T U - I||_F / d^2` (scalar).
pub fn orthogonality_paper(u: &Tensor) -> Result<Tensor> {
    let d = u.dim(0)? as f64;
    frobenius(&gram_minus_identity(u, true)?)? / (d * d)
}

/// Official code: `mean((U U^T - I)^2)` (scalar).
pub fn orthogonality_official(u: &Tensor) -> Result<Tensor> {
    gram_minus_identity(u, false)?.sqr()?.mean_all()
}

/// `prod_i |lambda_i|` over the modes of `(s, d)` and `prod_i ||lambda_i||_F`.
fn mode_products(lambdas: &Tensor) -> Result<(Tensor, Tensor)> {
    let abs = lambdas.abs()?;
    let s = abs.dim(0)?;
    let mut prod = abs.get(0)?;
    let mut norms = frobenius(&abs.get(0)?)?;
    for i in 1..s {
        prod = (prod * abs.get(i)?)?;
        norms = (norms * frobenius(&abs.get(i)?)?)?;
    }
    Ok((prod, norms))
}

/// Paper: `sum_k |prod_i |lambda_ik| - 1| / prod_i ||lambda_i||_F` for diagonals `(s, d)`.
pub fn lambda_paper(lambdas: &Tensor) -> Result<Tensor> {
    let (prod, norms) = mode_products(lambdas)?;
    (prod - 1.0)?.abs()?.sum_all()?.broadcast_div(&norms)
}

/// Official code: `mean_k smoothL1(prod_i |lambda_ik|, 1) / prod_i ||lambda_i||` (beta 1).
pub fn lambda_official(lambdas: &Tensor) -> Result<Tensor> {
    let (prod, norms) = mode_products(lambdas)?;
    let a = (prod - 1.0)?.abs()?;
    let m = a.clamp(0.0, 1.0)?;
    let smooth = ((m.sqr()? * 0.5)? + (a - &m)?)?;
    smooth.mean_all()?.broadcast_div(&norms)
}

/// The two regularisation terms summed over all DCR blocks (scalars; zero for the direct
/// `G` variant, which has neither `U` nor `Lambda`, and for the monocular model).
#[derive(Debug, Clone)]
pub struct Regularization {
    /// Sum of `L_o(U)`.
    pub orthogonality: Tensor,
    /// Sum of `L_Lambda`.
    pub lambda: Tensor,
}

/// Computes [`Regularization`] for `model` in the chosen form.
pub fn regularization(model: &ChiTransformer, form: RegularizerForm) -> Result<Regularization> {
    let polars: Vec<_> = model
        .dcr_blocks()
        .iter()
        .filter_map(|b| b.ca.as_ref().map(|ca| ca.polar()))
        .collect();
    let dev = polars
        .first()
        .and_then(|p| p.u().map(|u| u.device().clone()))
        .unwrap_or(candle_core::Device::Cpu);
    let mut orthogonality = Tensor::zeros((), DType::F32, &dev)?;
    let mut lambda = Tensor::zeros((), DType::F32, &dev)?;
    for polar in polars {
        if let Some(u) = polar.u() {
            let term = match form {
                RegularizerForm::Paper => orthogonality_paper(u)?,
                RegularizerForm::Official => orthogonality_official(u)?,
            };
            orthogonality = (orthogonality + term)?;
        }
        if let Some(l) = polar.lambdas()? {
            let term = match form {
                RegularizerForm::Paper => lambda_paper(&l)?,
                RegularizerForm::Official => lambda_official(&l)?,
            };
            lambda = (lambda + term)?;
        }
    }
    Ok(Regularization {
        orthogonality,
        lambda,
    })
}

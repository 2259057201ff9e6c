//! Introspection forward: per DCR block the attention maps of chosen query tokens, the heat
//! map and the learned geometry, as plain tensors (detached) for visualisation.

use candle_core::Tensor;

use crate::error::{ModelError, Result};
use crate::model::{ChiOutput, ChiTransformer, ForwardOptions};
use crate::regularizers::orthogonality_paper;

/// Which master patch tokens to report attention for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Queries {
    /// Every patch token.
    All,
    /// Patch indices in row-major grid order (`row * cols + col`).
    Tokens(Vec<usize>),
}

/// What one DCR block did. `Q` is the number of selected queries, `N` the number of
/// patch tokens, `s` the number of modes.
#[derive(Debug, Clone)]
pub struct DcrIntrospection {
    /// The selected query indices.
    pub queries: Vec<usize>,
    /// Content (polarized) attention `(B, s, Q, N)`.
    pub content: Tensor,
    /// Positional attention `(B, Q, N)`; `None` in GPCA mode `none`.
    pub positional: Option<Tensor>,
    /// Combined attention `(B, s, Q, N)`.
    pub combined: Tensor,
    /// Entropy of the combined attention `(B, s, Q)`.
    pub entropy: Tensor,
    /// Heat of every patch `(B, rows, cols)`.
    pub heat: Tensor,
    /// Curve coefficients `v_i` `(rows, cols, 6)`; `None` in GPCA mode `none`.
    pub coefficients: Option<Tensor>,
    /// `sigmoid(g)` `(1,)`.
    pub gate: Option<Tensor>,
    /// `|tau|` `(1,)`.
    pub tau: Option<Tensor>,
    /// `|Lambda_i|` `(s, d)` (spectral variant).
    pub lambdas: Option<Tensor>,
    /// `||U^T U - I||_F / d^2` (scalar, spectral variant).
    pub orthogonality_error: Option<Tensor>,
}

/// Introspection of a whole forward pass.
#[derive(Debug, Clone)]
pub struct Introspection {
    /// Token grid `(rows, cols)`.
    pub grid: (usize, usize),
    /// One entry per DCR block (none in the monocular model).
    pub blocks: Vec<DcrIntrospection>,
}

/// Detaches an optional tensor.
fn detach(t: Option<Tensor>) -> Option<Tensor> {
    t.map(|t| t.detach())
}

impl ChiTransformer {
    /// Runs [`ChiTransformer::forward_with`] and also reports, per DCR block, the attention of
    /// the selected `queries` and the learned quantities.
    pub fn introspect(
        &self,
        master: &Tensor,
        reference: &Tensor,
        opts: &ForwardOptions,
        queries: &Queries,
    ) -> Result<(ChiOutput, Introspection)> {
        let run = self.run(master, reference, opts)?;
        let (rows, cols) = run.grid;
        let n = rows * cols;
        let selected: Vec<usize> = match queries {
            Queries::All => (0..n).collect(),
            Queries::Tokens(t) => t.clone(),
        };
        if let Some(&bad) = selected.iter().find(|&&q| q >= n) {
            return Err(ModelError::Input {
                name: "queries".into(),
                reason: format!("token {bad} outside the {rows}x{cols} grid"),
            });
        }
        let dev = master.device();
        let idx = Tensor::new(selected.iter().map(|&q| q as u32).collect::<Vec<_>>(), dev)?;
        let b = master.dim(0)?;
        let mut blocks = Vec::with_capacity(run.traces.len());
        let cas = self.dcr_blocks().iter().filter_map(|b| b.ca.as_ref());
        for (trace, ca) in run.traces.iter().zip(cas) {
            let gpca = ca.gpca();
            let polar = ca.polar();
            let positional = trace
                .positional
                .as_ref()
                .map(|p| {
                    let p = p.index_select(&idx, 1)?;
                    let (_, q, k) = p.dims3()?;
                    p.broadcast_as((b, q, k))?.contiguous()
                })
                .transpose()?;
            let coefficients = gpca
                .coefficients(run.grid, dev)?
                .map(|c| c.reshape((rows, cols, 6)))
                .transpose()?;
            blocks.push(DcrIntrospection {
                queries: selected.clone(),
                content: trace.content.index_select(&idx, 2)?.detach(),
                positional: detach(positional),
                combined: trace.combined.index_select(&idx, 2)?.detach(),
                entropy: trace.entropy.index_select(&idx, 2)?.detach(),
                heat: trace.heat.reshape((b, rows, cols))?.detach(),
                coefficients: detach(coefficients),
                gate: detach(gpca.gate()?),
                tau: detach(gpca.tau()?),
                lambdas: detach(polar.lambdas()?),
                orthogonality_error: detach(polar.u().map(orthogonality_paper).transpose()?),
            });
        }
        Ok((
            run.output,
            Introspection {
                grid: run.grid,
                blocks,
            },
        ))
    }
}

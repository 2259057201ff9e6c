//! Parameter counts per block and an analytic FLOPs-per-pair estimate (`chi model info`).

use std::fmt;

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};

use crate::config::{ChiConfig, EmbedConfig, ModeCombine, PolarVariant, Tap};
use crate::error::Result;
use crate::model::{ChiTransformer, EMBED_PREFIX};

/// Parameter count of one block.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BlockParams {
    /// Block name: the parameter-name prefix up to its first index (e.g. `dcr.0`).
    pub name: String,
    /// Number of scalar parameters.
    pub params: usize,
}

/// Size and cost summary of a configuration.
#[derive(Debug, Clone)]
pub struct ModelInfo {
    /// Image size `[H, W]` the FLOPs refer to.
    pub image_size: [usize; 2],
    /// Parameters per block, in model order.
    pub blocks: Vec<BlockParams>,
    /// All parameters.
    pub total_params: usize,
    /// Parameters of the patch embedding (`embed.*`).
    pub embed_params: usize,
    /// Estimated FLOPs (multiply-add = 2) of a training forward of one pair (both views
    /// decoded); a backward costs roughly twice this.
    pub flops_per_pair: f64,
    /// Estimated FLOPs of master-only inference of one pair.
    pub flops_inference: f64,
}

/// Block name of a parameter: components up to the first numeric one, else the first two.
fn block_of(name: &str) -> String {
    let parts: Vec<&str> = name.split('.').collect();
    let end = parts
        .iter()
        .position(|p| p.parse::<usize>().is_ok())
        .map_or(2.min(parts.len()), |i| i + 1);
    parts[..end].join(".")
}

/// Order of blocks as built: embedding, tokens, towers, DCR blocks, decoder.
fn block_rank(name: &str) -> (usize, Vec<usize>, String) {
    let head = name.split('.').next().unwrap_or("");
    let rank = [
        "embed",
        "tokens",
        "tower",
        "master",
        "reference",
        "dcr",
        "decoder",
    ]
    .iter()
    .position(|h| *h == head)
    .unwrap_or(7);
    let numbers = name.split('.').filter_map(|p| p.parse().ok()).collect();
    (rank, numbers, name.to_string())
}

/// `2 * c_in * c_out * k^2` per output pixel times `pixels`.
fn conv(c_in: usize, c_out: usize, k: usize, pixels: usize) -> f64 {
    2.0 * (c_in * c_out * k * k * pixels) as f64
}

/// Patch embedding of one image of `h x w` pixels.
fn embed_flops(cfg: &ChiConfig, h: usize, w: usize) -> f64 {
    let px = |stride: usize| (h / stride) * (w / stride);
    let backbone = match &cfg.embed {
        EmbedConfig::Stem { widths } => {
            let mut c_in = 3;
            let mut f = 0.0;
            for (k, &c) in widths.iter().enumerate() {
                f += conv(c_in, c, 3, px(2 << k));
                c_in = c;
            }
            f
        }
        EmbedConfig::Resnet { layers, width } => {
            let mut f = conv(3, *width, 7, px(2));
            let mut c_in = *width;
            for (k, &n) in layers.iter().enumerate() {
                let (mid, out, s) = (width << k, 4 * (width << k), 4 << k);
                for b in 0..n {
                    let ci = if b == 0 { c_in } else { out };
                    let in_px = if b == 0 && k > 0 { px(s / 2) } else { px(s) };
                    f += conv(ci, mid, 1, in_px)
                        + conv(mid, mid, 3, px(s))
                        + conv(mid, out, 1, px(s));
                    if b == 0 {
                        f += conv(ci, out, 1, px(s));
                    }
                }
                c_in = out;
            }
            f
        }
    };
    backbone + conv(cfg.embed.out_channels(), cfg.dim, 1, px(cfg.patch_size()))
}

/// One SA layer on `n1` tokens.
fn sa_flops(cfg: &ChiConfig, n1: usize) -> f64 {
    let (d, hid, n) = (cfg.dim as f64, (cfg.mlp_ratio * cfg.dim) as f64, n1 as f64);
    2.0 * n * d * 3.0 * d + 4.0 * n * n * d + 2.0 * n * d * d + 4.0 * n * d * hid
}

/// One cross-attention on `n` patch tokens.
fn ca_flops(cfg: &ChiConfig, n: usize) -> f64 {
    let (d, hid, s) = (
        cfg.dim as f64,
        (cfg.mlp_ratio * cfg.dim) as f64,
        cfg.polarized.modes as f64,
    );
    let n = n as f64;
    let form = match cfg.polarized.variant {
        PolarVariant::Spectral => 4.0 * n * d * d,
        PolarVariant::Direct => s * 2.0 * n * d * d,
    };
    let combine = match cfg.polarized.combine {
        ModeCombine::Project => 2.0 * n * s * d * d,
        ModeCombine::HardRouting => 0.0,
    };
    form + s * 4.0 * n * n * d + combine + 2.0 * (n + 1.0) * (2.0 * d * hid + hid * d)
}

/// Decoder for one view.
fn decoder_flops(cfg: &ChiConfig, h: usize, w: usize) -> f64 {
    let px = |stride: usize| (h / stride) * (w / stride);
    let (f, d, p) = (cfg.decoder.features, cfg.dim, cfg.patch_size());
    let taps = &cfg.decoder.taps;
    let mut total = 0.0;
    for (k, tap) in taps.iter().enumerate() {
        let s = tap.stride();
        total += match *tap {
            Tap::Embed { index } => conv(cfg.embed.tap_channels()[index], f, 3, px(s)),
            Tap::Level { stride, .. } => {
                let resample = if stride > p {
                    conv(f, f, 3, px(stride))
                } else if stride < p {
                    conv(f, f, p / stride, px(p))
                } else {
                    0.0
                };
                2.0 * (px(p) * 2 * d * d) as f64 + conv(d, f, 1, px(p)) + resample
            }
        };
        let rcu_convs = if k > 0 { 4.0 } else { 2.0 };
        let up = taps.get(k + 1).is_none_or(|n| n.stride() < s);
        let out_px = if up { 4 * px(s) } else { px(s) };
        total += rcu_convs * conv(f, f, 3, px(s)) + conv(f, f, 1, out_px);
    }
    let half = (f / 2).max(1);
    let hc = cfg.decoder.head_channels;
    let last = taps.last().map_or(4, Tap::stride);
    total
        + conv(f, half, 3, px(last / 2))
        + conv(half, hc, 3, px(last / 4))
        + conv(hc, 1, 1, px(last / 4))
}

impl ModelInfo {
    /// Builds `cfg` on the CPU to count its parameters and estimates FLOPs at `image_size`
    /// (default: the config's training size).
    pub fn new(cfg: &ChiConfig, image_size: Option<[usize; 2]>) -> Result<Self> {
        let varmap = VarMap::new();
        ChiTransformer::new(
            cfg,
            VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
        )?;
        let mut blocks: Vec<BlockParams> = Vec::new();
        let (mut total, mut embed) = (0, 0);
        {
            let data = varmap.data().lock().unwrap_or_else(|e| e.into_inner());
            for (name, var) in data.iter() {
                let n = var.elem_count();
                total += n;
                if name.starts_with(EMBED_PREFIX) {
                    embed += n;
                }
                let block = block_of(name);
                match blocks.iter_mut().find(|b| b.name == block) {
                    Some(b) => b.params += n,
                    None => blocks.push(BlockParams {
                        name: block,
                        params: n,
                    }),
                }
            }
        }
        blocks.sort_by_key(|b| block_rank(&b.name));
        let [h, w] = image_size.unwrap_or(cfg.image_size);
        let p = cfg.patch_size();
        let n = (h / p) * (w / p);
        let embed_f = embed_flops(cfg, h, w);
        let sa = sa_flops(cfg, n + 1);
        let ca = if cfg.stereo {
            cfg.l_dcr as f64 * ca_flops(cfg, n)
        } else {
            0.0
        };
        let dec = decoder_flops(cfg, h, w);
        let sa_layers = (cfg.l_sa + cfg.l_dcr) as f64;
        Ok(Self {
            image_size: [h, w],
            blocks,
            total_params: total,
            embed_params: embed,
            flops_per_pair: 2.0 * embed_f + 2.0 * sa_layers * sa + ca + 2.0 * dec,
            flops_inference: 2.0 * embed_f + (2.0 * sa_layers - 1.0) * sa + ca + dec,
        })
    }
}

impl fmt::Display for ModelInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{:<32} {:>14}", "block", "parameters")?;
        for b in &self.blocks {
            writeln!(f, "{:<32} {:>14}", b.name, b.params)?;
        }
        writeln!(f, "{:<32} {:>14}", "total", self.total_params)?;
        writeln!(f, "{:<32} {:>14}", "  of which embed.*", self.embed_params)?;
        writeln!(
            f,
            "FLOPs per pair at {}x{}: {:.2} GFLOP training forward (both views), {:.2} GFLOP inference",
            self.image_size[0],
            self.image_size[1],
            self.flops_per_pair / 1e9,
            self.flops_inference / 1e9
        )
    }
}

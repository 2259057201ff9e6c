//! Dataset splits, augmentation and batches.
//!
//! A split is a list of dataset folders that share one rig (camera model, intrinsics, size,
//! baseline); [`check_split`] refuses splits that share a scene (by the manifest's
//! `scene.sha256`), so train, val and test never see the same geometry.
//!
//! Training batches ([`StereoData::train_batch`]) are a pure function of (seed, step):
//! - frame order: sample `g = step * batch_size + b` of the run is position `g % len` of a
//!   seeded permutation of all frames for epoch `g / len`;
//! - one crop offset (random, or the frame's centre: [`CropPlacement`]) and one flip decision
//!   per batch (the batch shares one camera);
//! - colour jitter per pair (brightness, then contrast about the pair's mean grey, then
//!   saturation about each pixel's grey, Rec. 601 weights, clamped to [0, 1]) with the same
//!   factors for both views, so corresponding pixels stay photometrically consistent.
//!
//! A stereo flip mirrors both images and swaps the views: the mirrored right image is the new
//! master (a mirrored right camera is a left camera), the ground truth is the mirrored right
//! view's depth, and the principal point becomes `cx' = W - 1 - cx` (pixel-centre
//! convention). A crop at `(x0, y0)` shifts the principal point by `(-x0, -y0)`; the batch's
//! [`StereoRig`] reflects both (crop first, then flip).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use chi_dataset::{Dataset, DatasetError, ViewData};
use chi_geometry::{Camera, DepthKind, Intrinsics, RigPair, StereoRig, View};
use glam::{DVec2, DVec3};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The depth quantity the model predicts and is evaluated on: z-depth (depth.exr) for pinhole
/// rigs, range (range.exr) for fisheye / Kannala-Brandt rigs. A pinhole view without a depth
/// file gets z = range * cos(theta) from the camera model.
pub fn target_depth(view: &ViewData, rig: &StereoRig) -> Vec<f32> {
    match (rig.camera.projection.depth_kind(), &view.depth) {
        (DepthKind::ZDepth, Some(z)) => z.clone(),
        (DepthKind::ZDepth, None) => {
            let w = view.width as usize;
            let cam = &rig.camera;
            let cos_theta = |k: usize| {
                cam.unproject(DVec2::new((k % w) as f64, (k / w) as f64))
                    .map_or(0.0, |d| d.z)
            };
            view.range
                .iter()
                .enumerate()
                .map(|(k, &r)| (r as f64 * cos_theta(k)) as f32)
                .collect()
        }
        _ => view.range.clone(),
    }
}

/// The master-camera point of pixel `px` whose [`target_depth`] is `depth`: along the pixel's
/// ray to z = `depth` for pinhole rigs, at range `depth` otherwise; `None` where the pixel has
/// no ray.
pub fn target_point(rig: &StereoRig, px: DVec2, depth: f64) -> Option<DVec3> {
    let ray = rig.camera.unproject(px)?;
    Some(rig.camera.projection.depth_kind().point_on_ray(ray, depth))
}

/// The data section of a training config: dataset folders per split and augmentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// Training dataset folders.
    pub train: Vec<PathBuf>,
    /// Validation dataset folders.
    pub val: Vec<PathBuf>,
    /// Test dataset folders.
    pub test: Vec<PathBuf>,
    /// `[H, W]` crop for training (`None`: full frames), placed as `crop_placement` says.
    pub crop: Option<[usize; 2]>,
    /// Where the training crop is cut: anywhere, drawn per batch (default), or always at the
    /// frame's centre.
    #[serde(default, skip_serializing_if = "CropPlacement::is_random")]
    pub crop_placement: CropPlacement,
    /// Random horizontal stereo flip (mirror both views and swap them), probability 1/2.
    pub flip: bool,
    /// Largest relative brightness / contrast / saturation change, in [0, 1]; 0 = off.
    pub color_jitter: f32,
    /// Stereo pairs per training batch.
    pub batch_size: usize,
    /// With `crop`: each training batch also carries its whole frames ([`Batch::context`]), on
    /// which the stereo hints are found, so that a crop's border pixels whose match leaves the
    /// crop but not the frame get hints (the master's unmatched left strip then has targets in
    /// training). The hints then cost a sweep of both whole views per step, about
    /// `H W / (h w)` times the crop's. Default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub full_frames: bool,
    /// The cameras of the datasets' rig used as master and reference (any two cameras of one
    /// image size, by name, e.g. `pair = { master = "front", reference = "front_right" }`); absent: the
    /// rig's first pair (left/right for a stereo dataset).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pair: Option<RigPair>,
}

/// Where a training crop ([`DataConfig::crop`]) is cut from the frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CropPlacement {
    /// Anywhere in the frame, one offset drawn per batch.
    #[default]
    Random,
    /// Always the frame's centre (offsets `(W - w) / 2`, `(H - h) / 2`, rounded down): with
    /// frames rendered wider than the test camera at its focal length (by an even number of
    /// pixels each way), the crop is the test camera's view exactly (and with
    /// [`DataConfig::full_frames`] only the hints see beyond it).
    #[serde(alias = "center")]
    Centre,
}

impl CropPlacement {
    /// Whether this is the default, [`CropPlacement::Random`].
    pub fn is_random(&self) -> bool {
        *self == Self::Random
    }
}

/// Why a split could not be opened or a batch not be made.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A dataset folder could not be read (names the file, frame or folder).
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A split with no dataset folder.
    #[error("no dataset folders given")]
    NoDatasets,
    /// Two datasets of one split have different rigs.
    #[error("{other}: rig differs from {first} in {field} ({other_value} vs {first_value}); every dataset of a split must have the same camera models, intrinsics, sizes, baseline, rotation and direction of the pair")]
    RigMismatch {
        /// The first dataset folder of the split.
        first: PathBuf,
        /// The differing dataset folder.
        other: PathBuf,
        /// The manifest field that differs.
        field: &'static str,
        /// Its value in `first`.
        first_value: String,
        /// Its value in `other`.
        other_value: String,
    },
    /// Two splits contain the same scene.
    #[error("scene {sha256} is in the {split_a} split ({dir_a}) and in the {split_b} split ({dir_b}); splits must not share a scene")]
    SharedScene {
        /// The manifests' `scene.sha256`.
        sha256: String,
        /// The earlier split.
        split_a: &'static str,
        /// Its dataset folder with the scene.
        dir_a: PathBuf,
        /// The later split.
        split_b: &'static str,
        /// Its dataset folder with the scene.
        dir_b: PathBuf,
    },
    /// The datasets of a split hold no frames.
    #[error("{dirs}: the datasets hold no frames")]
    Empty {
        /// The folders, comma-separated.
        dirs: String,
    },
    /// A data config field is unusable for these datasets.
    #[error("data config `{field}`: {problem}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// Evaluation frames outside the split.
    #[error("frames {start}..{end} requested, the split has {len} frames", end = start + count)]
    FrameRange {
        /// First frame.
        start: usize,
        /// Number of frames.
        count: usize,
        /// Frames in the split.
        len: usize,
    },
    /// Building a tensor failed.
    #[error("batch tensor: {0}")]
    Tensor(#[from] candle_core::Error),
}

/// A batch of stereo pairs, NCHW.
#[derive(Debug, Clone)]
pub struct Batch {
    /// Master images `(B, 3, H, W)`, f32 in [0, 1].
    pub master: Tensor,
    /// Reference images `(B, 3, H, W)`, f32 in [0, 1].
    pub reference: Tensor,
    /// Ground truth [`target_depth`] of the master view `(B, 1, H, W)`, metres, 0 where invalid.
    pub gt_depth: Tensor,
    /// Ground-truth validity `(B, 1, H, W)`, f32 in {0, 1} (mask.png and depth > 0).
    pub gt_valid: Tensor,
    /// Foreground of the master view `(B, 1, H, W)`, f32 in {0, 1} (foreground.png), when
    /// every pair of the batch has one.
    pub gt_foreground: Option<Tensor>,
    /// The rig after crop and flip, shared by the batch.
    pub rig: StereoRig,
    /// (dataset folder, frame id) of each pair.
    pub frames: Vec<(PathBuf, String)>,
    /// The whole frames a cropped training batch was cut from, with
    /// [`DataConfig::full_frames`]; `None` otherwise.
    pub context: Option<Box<FrameContext>>,
}

/// The whole frames of a cropped batch ([`DataConfig::full_frames`]): where the batch's border
/// pixels, whose matches may leave the crop, still find them (the stereo hints,
/// [`crate::stereo_hints`]).
#[derive(Debug, Clone)]
pub struct FrameContext {
    /// The same pairs uncropped, mirrored and swapped like the batch, with their rig and ground
    /// truth (its own `context` is `None`; training reads only its images and rig), jittered as
    /// the batch is, so that its window is the batch.
    pub full: Batch,
    /// Column of the batch's first pixel in `full`.
    pub x0: usize,
    /// Row of the batch's first pixel in `full`.
    pub y0: usize,
    /// The batch's height, pixels.
    pub height: usize,
    /// The batch's width, pixels.
    pub width: usize,
}

impl Batch {
    /// Pairs `start..start + len` of the batch (its rig shared), with their whole frames.
    pub fn slice(&self, start: usize, len: usize) -> candle_core::Result<Batch> {
        let rows = |t: &Tensor| t.narrow(0, start, len);
        Ok(Batch {
            master: rows(&self.master)?,
            reference: rows(&self.reference)?,
            gt_depth: rows(&self.gt_depth)?,
            gt_valid: rows(&self.gt_valid)?,
            gt_foreground: self.gt_foreground.as_ref().map(rows).transpose()?,
            rig: self.rig.clone(),
            frames: self.frames[start..start + len].to_vec(),
            context: match &self.context {
                Some(c) => Some(Box::new(FrameContext {
                    full: c.full.slice(start, len)?,
                    ..**c
                })),
                None => None,
            },
        })
    }

    /// The batch cut into `parts` consecutive slices as equal as possible (the first ones a
    /// pair longer), `parts` clamped to `1..=` the batch size.
    pub fn split(&self, parts: usize) -> candle_core::Result<Vec<Batch>> {
        let n = self.master.dim(0)?;
        let parts = parts.clamp(1, n.max(1));
        let mut start = 0;
        (0..parts)
            .map(|i| {
                let len = n / parts + usize::from(i < n % parts);
                let slice = self.slice(start, len);
                start += len;
                slice
            })
            .collect()
    }
}

impl FrameContext {
    /// The batch's window `(B, C, height, width)` of a map `(B, C, H, W)` over the whole frames.
    pub fn crop(&self, map: &Tensor) -> candle_core::Result<Tensor> {
        map.narrow(2, self.y0, self.height)?
            .narrow(3, self.x0, self.width)
    }
}

/// The flags of a `{0, 1}` mask tensor ([`Batch::gt_valid`], [`Batch::gt_foreground`]), flattened.
pub fn mask_flags(mask: &Tensor) -> candle_core::Result<Vec<bool>> {
    Ok(mask
        .flatten_all()?
        .to_vec1::<f32>()?
        .iter()
        .map(|&v| v > 0.5)
        .collect())
}

/// The opened datasets of one split.
#[derive(Debug, Clone)]
pub struct StereoData {
    datasets: Vec<Dataset>,
    /// (dataset index, frame index in its manifest) of every frame, in folder order.
    frames: Vec<(usize, usize)>,
    rig: StereoRig,
}

/// Manifest fields that must agree between the datasets of a split, with their values.
fn rig_fields(rig: &StereoRig) -> [(&'static str, String); 11] {
    let c = &rig.camera;
    let k = &c.intrinsics;
    [
        ("rig.camera.projection", format!("{:?}", c.projection)),
        ("rig.camera.intrinsics.fx", k.fx.to_string()),
        ("rig.camera.intrinsics.fy", k.fy.to_string()),
        ("rig.camera.intrinsics.cx", k.cx.to_string()),
        ("rig.camera.intrinsics.cy", k.cy.to_string()),
        ("rig.camera.size", format!("{}x{}", c.width, c.height)),
        ("rig.camera.max_theta", c.max_theta.to_string()),
        ("rig.baseline", rig.baseline.to_string()),
        ("rig.rotation", format!("{:?}", rig.rotation)),
        ("rig.direction", format!("{:?}", rig.direction)),
        (
            "rig.reference_camera",
            format!("{:?}", rig.camera_of(View::Reference)),
        ),
    ]
}

/// Fails naming the first file of a frame listed in the manifest that is absent.
fn check_files(data: &Dataset) -> Result<(), DatasetError> {
    data.check_complete()?;
    for frame in &data.manifest.frames {
        for view in View::BOTH {
            let dir = data.view_dir(frame, view);
            if let Some(name) = data
                .manifest
                .camera_files(data.camera_of(view))
                .into_iter()
                .find(|f| !dir.join(f).is_file())
            {
                return Err(DatasetError::MissingFrame {
                    path: data.dir.clone(),
                    frame: frame.id.clone(),
                    missing: dir.join(name),
                });
            }
        }
    }
    Ok(())
}

/// A deterministic random stream for (seed, purpose, index), independent across all three.
fn stream(seed: u64, purpose: u64, index: u64) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&purpose.to_le_bytes());
    key[16..24].copy_from_slice(&index.to_le_bytes());
    ChaCha8Rng::from_seed(key)
}

/// Purpose of the per-epoch frame permutation stream.
const SHUFFLE: u64 = 1;
/// Purpose of the per-step augmentation stream.
const AUGMENT: u64 = 2;

/// The part of a full frame a batch shows: a crop, optionally mirrored.
#[derive(Debug, Clone, Copy)]
struct Window {
    x0: usize,
    y0: usize,
    width: usize,
    height: usize,
    flip: bool,
}

impl Window {
    fn full(camera: &Camera) -> Self {
        Self {
            x0: 0,
            y0: 0,
            width: camera.width as usize,
            height: camera.height as usize,
            flip: false,
        }
    }

    /// Planar (CHW) f32 copy of the window of an interleaved image `src` of `channels`
    /// values per pixel and `full_width` pixels per row.
    fn extract<T: Copy>(
        &self,
        src: &[T],
        channels: usize,
        full_width: usize,
        to_f32: impl Fn(T) -> f32,
    ) -> Vec<f32> {
        let mut out = Vec::with_capacity(channels * self.width * self.height);
        for c in 0..channels {
            for j in 0..self.height {
                for i in 0..self.width {
                    let x = self.x0 + if self.flip { self.width - 1 - i } else { i };
                    out.push(to_f32(src[((self.y0 + j) * full_width + x) * channels + c]));
                }
            }
        }
        out
    }

    /// Column and row of this window's first pixel in `full`, the whole frame mirrored like it
    /// (a mirrored window's first column is its crop's last).
    fn origin_in(&self, full: &Window) -> (usize, usize) {
        let x0 = if self.flip {
            full.width - self.x0 - self.width
        } else {
            self.x0
        };
        (x0, self.y0)
    }

    /// The rig seen through the window: each camera's principal point shifted by the crop, then
    /// mirrored.
    fn rig(&self, rig: &StereoRig) -> StereoRig {
        let through = |camera: &Camera| {
            let k = camera.intrinsics;
            let cx = k.cx - self.x0 as f64;
            let cx = if self.flip {
                self.width as f64 - 1.0 - cx
            } else {
                cx
            };
            let intrinsics = Intrinsics {
                cx,
                cy: k.cy - self.y0 as f64,
                ..k
            };
            Camera {
                intrinsics,
                width: self.width as u32,
                height: self.height as u32,
                ..*camera
            }
        };
        StereoRig {
            camera: through(&rig.camera),
            reference_camera: rig.reference_camera.as_ref().map(through),
            ..*rig
        }
    }
}

/// Photometric jitter factors of one pair.
#[derive(Debug, Clone, Copy)]
struct Jitter {
    brightness: f32,
    contrast: f32,
    saturation: f32,
}

/// Rec. 601 luma of planar RGB pixel `p` of planes of `n` pixels.
fn grey(img: &[f32], n: usize, p: usize) -> f32 {
    0.299 * img[p] + 0.587 * img[n + p] + 0.114 * img[2 * n + p]
}

impl Jitter {
    /// Factors uniform in [1 - amount, 1 + amount]; `None` when `amount` is 0.
    fn draw(rng: &mut ChaCha8Rng, amount: f32) -> Option<Self> {
        (amount > 0.0).then(|| {
            let mut factor = || rng.gen_range(1.0 - amount..=1.0 + amount);
            Self {
                brightness: factor(),
                contrast: factor(),
                saturation: factor(),
            }
        })
    }

    /// Applies the same brightness, contrast and saturation change to both planar images, the
    /// contrast about the brightened pair's mean grey; returns that mean.
    fn apply(&self, mut views: [&mut Vec<f32>; 2]) -> f32 {
        self.brighten(&mut views);
        let n = views[0].len() / 3;
        let mean = views
            .iter()
            .map(|img| (0..n).map(|p| grey(img, n, p) as f64).sum::<f64>())
            .sum::<f64>()
            / (2 * n).max(1) as f64;
        let mean = mean as f32;
        self.contrast_and_saturation(views, mean);
        mean
    }

    /// [`Self::apply`] with the contrast about a given mean grey (another cut of the same pair's).
    fn apply_about(&self, mut views: [&mut Vec<f32>; 2], mean: f32) {
        self.brighten(&mut views);
        self.contrast_and_saturation(views, mean);
    }

    fn brighten(&self, views: &mut [&mut Vec<f32>; 2]) {
        for img in views.iter_mut() {
            img.iter_mut().for_each(|v| *v *= self.brightness);
        }
    }

    fn contrast_and_saturation(&self, views: [&mut Vec<f32>; 2], mean: f32) {
        let n = views[0].len() / 3;
        for img in views {
            img.iter_mut()
                .for_each(|v| *v = (*v - mean) * self.contrast + mean);
            for p in 0..n {
                let g = grey(img, n, p);
                for c in 0..3 {
                    let v = &mut img[c * n + p];
                    *v = ((*v - g) * self.saturation + g).clamp(0.0, 1.0);
                }
            }
        }
    }
}

/// One pair as planar f32 arrays.
struct Sample {
    master: Vec<f32>,
    reference: Vec<f32>,
    gt: Vec<f32>,
    valid: Vec<f32>,
    foreground: Option<Vec<f32>>,
}

/// Planar f32 `[0, 1]` copy of an interleaved 8-bit RGB image (CHW order).
pub(crate) fn rgb_planes(rgb: &[u8], width: usize, height: usize) -> Vec<f32> {
    Window {
        x0: 0,
        y0: 0,
        width,
        height,
        flip: false,
    }
    .extract(rgb, 3, width, |v| v as f32 / 255.0)
}

impl StereoData {
    /// Opens the dataset folders of a split with their rigs' default pair
    /// ([`Self::open_pair`]).
    pub fn open(dirs: &[PathBuf]) -> Result<Self, DataError> {
        Self::open_pair(dirs, None)
    }

    /// Opens the dataset folders of a split, `pair` (or each rig's first pair) as master and
    /// reference, a reference of another image size on the master's grid
    /// ([`crate::pair_grid`]). Fails naming the camera when a rig lacks it, naming the file
    /// when a frame listed in a manifest misses a file, and naming both folders and the field
    /// when two datasets have different pairs.
    pub fn open_pair(dirs: &[PathBuf], pair: Option<&RigPair>) -> Result<Self, DataError> {
        let datasets = dirs
            .iter()
            .map(|dir| {
                let data = Dataset::open(dir)?;
                let mut data = match pair {
                    Some(p) => data.with_pair(&p.master, &p.reference)?,
                    None => data,
                };
                data.rig = crate::pair_grid::on_master_grid(&data.rig);
                Ok::<_, DataError>(data)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let first = datasets.first().ok_or(DataError::NoDatasets)?;
        let first_fields = rig_fields(&first.rig);
        for other in &datasets[1..] {
            let differing = first_fields
                .iter()
                .zip(rig_fields(&other.rig))
                .find(|(a, b)| a.1 != b.1);
            if let Some(((field, first_value), (_, other_value))) = differing {
                return Err(DataError::RigMismatch {
                    first: first.dir.clone(),
                    other: other.dir.clone(),
                    field,
                    first_value: first_value.clone(),
                    other_value,
                });
            }
        }
        for data in &datasets {
            check_files(data)?;
        }
        let frames = datasets
            .iter()
            .enumerate()
            .flat_map(|(d, data)| (0..data.manifest.frames.len()).map(move |f| (d, f)))
            .collect();
        let rig = first.rig;
        Ok(Self {
            datasets,
            frames,
            rig,
        })
    }

    /// Number of frames (stereo pairs) of the split.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether the split has no frame.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The dataset folders, in the order given to [`StereoData::open`].
    pub fn dirs(&self) -> Vec<&Path> {
        self.datasets.iter().map(|d| d.dir.as_path()).collect()
    }

    /// The rig of the full, un-augmented frames.
    pub fn rig(&self) -> &StereoRig {
        &self.rig
    }

    /// The cameras of the datasets' rig that are master and reference.
    pub fn pair(&self) -> &RigPair {
        &self.datasets[0].pair
    }

    /// Training batch `step` of a run seeded with `seed`: frame order is a seeded permutation
    /// per epoch (sample `g = step * batch + b` is position `g % len` of epoch `g / len`), the
    /// crop offset (one per batch), the flip (one per batch) and the jitter (one per pair) are
    /// seeded from (seed, step) alone — so a resumed run sees identical batches.
    pub fn train_batch(
        &self,
        cfg: &DataConfig,
        seed: u64,
        step: usize,
        device: &Device,
    ) -> Result<Batch, DataError> {
        let n = self.len();
        if n == 0 {
            return Err(self.empty());
        }
        let bad = |field, problem: String| DataError::Config { field, problem };
        if cfg.batch_size == 0 {
            return Err(bad("batch_size", "must be at least 1".into()));
        }
        if !(0.0..=1.0).contains(&cfg.color_jitter) {
            return Err(bad(
                "color_jitter",
                format!("{} is outside [0, 1]", cfg.color_jitter),
            ));
        }
        if cfg.flip && !self.rig.is_rectified() {
            return Err(bad(
                "flip",
                format!(
                    "the pair is not rectified (reference turned by {:?}, centre along {:?} \
                     of the master), and the mirrored, swapped pair is another rig than the \
                     dataset's; set flip = false",
                    self.rig.rotation, self.rig.direction
                ),
            ));
        }
        if cfg.flip && !self.rig.has_like_cameras() {
            return Err(bad(
                "flip",
                "the pair's two cameras differ (lens or intrinsics), and the mirrored, swapped \
                 pair would predict the reference camera's depth; set flip = false"
                    .into(),
            ));
        }
        let full = Window::full(&self.rig.camera);
        let [height, width] = cfg.crop.unwrap_or([full.height, full.width]);
        if height == 0 || width == 0 || height > full.height || width > full.width {
            return Err(bad(
                "crop",
                format!(
                    "[{height}, {width}] ([H, W]) must be non-zero and fit the {}x{} (HxW) frames",
                    full.height, full.width
                ),
            ));
        }
        if cfg.full_frames && cfg.crop.is_none() {
            return Err(bad(
                "full_frames",
                "needs a crop: without one the batch already holds the whole frames; set \
                 data.crop or leave full_frames out"
                    .into(),
            ));
        }
        if cfg.crop_placement == CropPlacement::Centre && cfg.crop.is_none() {
            return Err(bad(
                "crop_placement",
                "\"centre\" needs a crop; set data.crop or leave crop_placement out".into(),
            ));
        }
        let mut rng = stream(seed, AUGMENT, step as u64);
        // drawn in both placements, so the flips, jitter and order of a run are the same
        let (x0, y0) = (
            rng.gen_range(0..=full.width - width),
            rng.gen_range(0..=full.height - height),
        );
        let (x0, y0) = match cfg.crop_placement {
            CropPlacement::Random => (x0, y0),
            CropPlacement::Centre => ((full.width - width) / 2, (full.height - height) / 2),
        };
        let flip = cfg.flip && rng.gen_bool(0.5);
        let jitter: Vec<Option<Jitter>> = (0..cfg.batch_size)
            .map(|_| Jitter::draw(&mut rng, cfg.color_jitter))
            .collect();

        let first = step * cfg.batch_size;
        let mut orders = BTreeMap::new();
        let picks: Vec<usize> = (first..first + cfg.batch_size)
            .map(|g| {
                let order = orders.entry(g / n).or_insert_with(|| {
                    let mut order: Vec<usize> = (0..n).collect();
                    order.shuffle(&mut stream(seed, SHUFFLE, (g / n) as u64));
                    order
                });
                order[g % n]
            })
            .collect();
        self.batch(
            &picks,
            Window {
                x0,
                y0,
                width,
                height,
                flip,
            },
            &jitter,
            cfg.full_frames,
            device,
        )
    }

    /// Full, un-augmented frames `start..start + count` in order (evaluation).
    pub fn eval_batch(
        &self,
        start: usize,
        count: usize,
        device: &Device,
    ) -> Result<Batch, DataError> {
        if count == 0 || start + count > self.len() {
            return Err(DataError::FrameRange {
                start,
                count,
                len: self.len(),
            });
        }
        let picks: Vec<usize> = (start..start + count).collect();
        self.batch(
            &picks,
            Window::full(&self.rig.camera),
            &vec![None; count],
            false,
            device,
        )
    }

    fn empty(&self) -> DataError {
        DataError::Empty {
            dirs: self
                .datasets
                .iter()
                .map(|d| d.dir.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
        }
    }

    /// Reads frame `k` and cuts `window` out of it (swapping views when flipped), and with
    /// `whole` the whole frame mirrored like it, jittered alike: the same factors, the contrast
    /// about the window's mean grey, so the whole frame's window is the window's sample exactly.
    fn sample(
        &self,
        k: usize,
        window: &Window,
        whole: Option<&Window>,
        jitter: Option<Jitter>,
    ) -> Result<(Sample, Option<Sample>), DataError> {
        let (d, f) = self.frames[k];
        let (data, frame) = (&self.datasets[d], &self.datasets[d].manifest.frames[f]);
        let (left, right) = (
            data.read_view(frame, View::Master)?,
            crate::pair_grid::resample_view(
                data.read_view(frame, View::Reference)?,
                self.rig.camera.width,
                self.rig.camera.height,
            ),
        );
        let (master, reference) = if window.flip {
            (&right, &left)
        } else {
            (&left, &right)
        };
        let depth = target_depth(master, &self.rig);
        let ok: Vec<bool> = depth
            .iter()
            .zip(&master.mask)
            .map(|(&z, &m)| m > 0 && z > 0.0 && z.is_finite())
            .collect();
        let depth: Vec<f32> = depth
            .iter()
            .zip(&ok)
            .map(|(&z, &ok)| if ok { z } else { 0.0 })
            .collect();
        let cut = |w: &Window| self.cut(master, reference, &depth, &ok, w);
        let (mut sample, mut whole) = (cut(window), whole.map(cut));
        if let Some(j) = jitter {
            let mean = j.apply([&mut sample.master, &mut sample.reference]);
            if let Some(w) = &mut whole {
                j.apply_about([&mut w.master, &mut w.reference], mean);
            }
        }
        Ok((sample, whole))
    }

    /// The window of one frame's views and of the master's target depth `depth` (0 where
    /// `ok` is false).
    fn cut(
        &self,
        master: &ViewData,
        reference: &ViewData,
        depth: &[f32],
        ok: &[bool],
        window: &Window,
    ) -> Sample {
        let full_width = self.rig.camera.width as usize;
        Sample {
            master: window.extract(&master.rgb, 3, full_width, |v| v as f32 / 255.0),
            reference: window.extract(&reference.rgb, 3, full_width, |v| v as f32 / 255.0),
            gt: window.extract(depth, 1, full_width, |z| z),
            valid: window.extract(ok, 1, full_width, |ok| if ok { 1.0 } else { 0.0 }),
            foreground: master
                .foreground
                .as_ref()
                .map(|fg| window.extract(fg, 1, full_width, |v| if v > 127 { 1.0 } else { 0.0 })),
        }
    }

    /// The batch of frames `picks` through `window`; with `full_frames`, its
    /// [`Batch::context`]: the same frames whole, mirrored like the window.
    fn batch(
        &self,
        picks: &[usize],
        window: Window,
        jitter: &[Option<Jitter>],
        full_frames: bool,
        device: &Device,
    ) -> Result<Batch, DataError> {
        let full = Window {
            flip: window.flip,
            ..Window::full(&self.rig.camera)
        };
        let whole = full_frames.then_some(&full);
        let (samples, wholes): (Vec<Sample>, Vec<Option<Sample>>) = picks
            .par_iter()
            .zip(jitter)
            .map(|(&k, &j)| self.sample(k, &window, whole, j))
            .collect::<Result<Vec<_>, _>>()?
            .into_iter()
            .unzip();
        let context = match wholes.into_iter().collect::<Option<Vec<Sample>>>() {
            Some(wholes) if full_frames => {
                let (x0, y0) = window.origin_in(&full);
                Some(Box::new(FrameContext {
                    full: self.assemble(picks, &wholes, &full, None, device)?,
                    x0,
                    y0,
                    height: window.height,
                    width: window.width,
                }))
            }
            _ => None,
        };
        self.assemble(picks, &samples, &window, context, device)
    }

    /// Stacks the samples of frames `picks`, cut through `window`, into a batch.
    fn assemble(
        &self,
        picks: &[usize],
        samples: &[Sample],
        window: &Window,
        context: Option<Box<FrameContext>>,
        device: &Device,
    ) -> Result<Batch, DataError> {
        let (b, h, w) = (picks.len(), window.height, window.width);
        let stack = |part: fn(&Sample) -> &Vec<f32>, channels: usize| {
            Tensor::from_vec(
                samples
                    .iter()
                    .flat_map(|s| part(s).iter().copied())
                    .collect::<Vec<f32>>(),
                (b, channels, h, w),
                device,
            )
        };
        let frames = picks
            .iter()
            .map(|&k| {
                let (d, f) = self.frames[k];
                (
                    self.datasets[d].dir.clone(),
                    self.datasets[d].manifest.frames[f].id.clone(),
                )
            })
            .collect();
        Ok(Batch {
            master: stack(|s| &s.master, 3)?,
            reference: stack(|s| &s.reference, 3)?,
            gt_depth: stack(|s| &s.gt, 1)?,
            gt_valid: stack(|s| &s.valid, 1)?,
            gt_foreground: if samples.iter().all(|s| s.foreground.is_some()) {
                Some(stack(|s| s.foreground.as_ref().expect("checked"), 1)?)
            } else {
                None
            },
            rig: window.rig(&self.rig),
            frames,
            context,
        })
    }
}

/// Splits must not share a scene: fails naming the scene hash (manifest `scene.sha256`) and
/// both folders. Reads only the manifests.
pub fn check_split(cfg: &DataConfig) -> Result<(), DataError> {
    let mut seen: Vec<(String, &'static str, &PathBuf)> = Vec::new();
    for (split, dirs) in [
        ("train", &cfg.train),
        ("val", &cfg.val),
        ("test", &cfg.test),
    ] {
        for dir in dirs {
            let sha256 = Dataset::open(dir)?.manifest.scene.sha256;
            if let Some((_, split_a, dir_a)) =
                seen.iter().find(|(h, s, _)| *h == sha256 && *s != split)
            {
                return Err(DataError::SharedScene {
                    sha256,
                    split_a,
                    dir_a: (*dir_a).clone(),
                    split_b: split,
                    dir_b: dir.clone(),
                });
            }
            seen.push((sha256, split, dir));
        }
    }
    Ok(())
}

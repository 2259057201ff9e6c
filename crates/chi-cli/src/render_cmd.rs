//! `chi render`: a stereo dataset from a glTF scene.

use std::path::PathBuf;

use anyhow::{bail, Context};
use chi_geometry::{CameraSpec, Projection, Rig, RigRotation, RigSpec, StereoRig};
use chi_render::job::{self, RenderJob, Shard};
use chi_render::poses::PoseSource;
use chi_render::{EnvironmentSource, Lighting, MaterialModel, Sampling, Sensor};
use clap::{Args, ValueEnum};

use crate::progress;

/// Camera models `--camera` accepts.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum CameraKind {
    /// Rectilinear; the pair is rectified.
    Pinhole,
    /// Equidistant fisheye r = f theta, image circle inscribed in the image.
    Fisheye,
    /// Kannala-Brandt (OpenCV cv2.fisheye) with --distortion k1,k2,k3,k4.
    KannalaBrandt,
    /// Equisolid-angle fisheye r = 2 f sin(theta / 2).
    Equisolid,
    /// Stereographic fisheye r = 2 f tan(theta / 2).
    Stereographic,
    /// Orthographic fisheye r = f sin(theta), up to --fov 180.
    Orthographic,
    /// Double sphere (Usenko et al. 2018; Basalt/Kalibr "ds") with --xi and --alpha.
    DoubleSphere,
    /// Unified model / Mei (cv2.omnidir) with --xi and optionally --distortion k1,k2,p1,p2.
    Unified,
    /// Extended unified model (Basalt/Kalibr "eucm") with --alpha and --beta.
    ExtendedUnified,
}

impl CameraKind {
    /// The flag name, as typed.
    fn flag(self) -> &'static str {
        match self {
            CameraKind::Pinhole => "pinhole",
            CameraKind::Fisheye => "fisheye",
            CameraKind::KannalaBrandt => "kannala-brandt",
            CameraKind::Equisolid => "equisolid",
            CameraKind::Stereographic => "stereographic",
            CameraKind::Orthographic => "orthographic",
            CameraKind::DoubleSphere => "double-sphere",
            CameraKind::Unified => "unified",
            CameraKind::ExtendedUnified => "extended-unified",
        }
    }
}

/// Where poses come from (`--pose`).
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum PoseKind {
    /// Seeded random poses inside the scene's free space with --clearance from geometry.
    Random,
    /// The scene's perspective camera nodes (--camera-node picks one).
    Camera,
    /// --look-at eye and target; frames orbit the target.
    LookAt,
    /// A smooth path through --waypoints, frames at equal spacing along it, looking ahead.
    Path,
    /// A straight drive along the scene's free space (a generated street's road), looking
    /// ahead, at its middle height.
    Drive,
}

/// The points of `--waypoints` (a wrapper, so that clap takes one value, not many).
#[derive(Clone, Debug)]
pub struct Waypoints(pub Vec<[f64; 3]>);

/// Parses `;`-separated x,y,z points, e.g. "0,1.6,3;4,1.6,3".
fn waypoints(s: &str) -> Result<Waypoints, String> {
    s.split(';')
        .map(floats::<3>)
        .collect::<Result<_, _>>()
        .map(Waypoints)
}

/// Parses exactly `N` comma-separated numbers, e.g. "0,1.6,3".
pub fn floats<const N: usize>(s: &str) -> Result<[f64; N], String> {
    let values: Vec<f64> = s
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{s:?}: {e}"))?;
    values.try_into().map_err(|v: Vec<f64>| {
        format!(
            "{s:?} has {} numbers, {N} expected (comma-separated)",
            v.len()
        )
    })
}

/// Image size "WIDTHxHEIGHT".
#[derive(Clone, Copy, Debug)]
pub struct Size(pub u32, pub u32);

impl std::str::FromStr for Size {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("size {s:?} must be WIDTHxHEIGHT, e.g. 320x320");
        let (w, h) = s.split_once('x').ok_or_else(bad)?;
        Ok(Size(
            w.parse().map_err(|_| bad())?,
            h.parse().map_err(|_| bad())?,
        ))
    }
}

/// `chi render`'s defaults, also used by `chi demo` and `chi bench render`.
pub mod defaults {
    /// Fisheye field of view, degrees.
    pub const FOV_DEG: f64 = 190.0;
    /// Pinhole horizontal field of view, degrees.
    pub const HFOV_DEG: f64 = 90.0;
    /// Stereo baseline, metres.
    pub const BASELINE_M: f64 = 0.12;
    /// Largest toe-in or roll of the right camera, degrees.
    pub const MAX_REFERENCE_TURN_DEG: f64 = 30.0;
    /// Colour samples per pixel.
    pub const SPP: u32 = 4;
    /// Minimum distance from random camera positions to geometry, metres.
    pub const CLEARANCE_M: f64 = 0.3;
    /// Largest random pitch, degrees.
    pub const MAX_PITCH_DEG: f64 = 15.0;
    /// Largest random roll, degrees.
    pub const MAX_ROLL_DEG: f64 = 5.0;
    /// Largest image (pixels per view of a pair; a rig's views together hold at most twice
    /// this): 8192 x 8192, about 2.9 GB of frame buffers.
    pub const MAX_PIXELS: u64 = 8192 * 8192;
    /// Peak memory per pixel of a frame (both views), bytes: the peak RSS of one pinhole
    /// frame at 2048x2048 minus that at 512x512 (`/usr/bin/time -f %M chi --threads 1
    /// render --scene scenes/room-1.glb --camera pinhole --size NxN --frames 1 --spp 1`).
    pub const BYTES_PER_PIXEL: u64 = 43;
}

/// The stereo rig's camera and baseline.
#[derive(Args, Clone, Debug)]
pub struct RigArgs {
    /// Camera model.
    #[arg(long, value_enum, default_value = "fisheye")]
    pub camera: CameraKind,
    /// Image size WIDTHxHEIGHT.
    #[arg(long, default_value = "320x320")]
    pub size: Size,
    /// Fisheye field of view in degrees (the image circle; up to 220).
    #[arg(long, default_value_t = defaults::FOV_DEG)]
    pub fov: f64,
    /// Pinhole horizontal field of view in degrees.
    #[arg(long, default_value_t = defaults::HFOV_DEG)]
    pub hfov: f64,
    /// Explicit intrinsics fx,fy,cx,cy in pixels. Pinhole: instead of --hfov; fisheye models:
    /// with --fov as the lens's field of view (without it, the --fov circle is inscribed in the image).
    #[arg(long, value_parser = floats::<4>)]
    pub intrinsics: Option<[f64; 4]>,
    /// Distortion: k1,k2,k3,k4 for kannala-brandt (OpenCV's cv2.fisheye D), k1,k2,p1,p2 for
    /// unified (cv2.omnidir's D; default 0).
    #[arg(long, value_parser = floats::<4>, allow_hyphen_values = true)]
    pub distortion: Option<[f64; 4]>,
    /// xi of the double-sphere ([-1, 1]) or unified (>= 0) model.
    #[arg(long, allow_negative_numbers = true)]
    pub xi: Option<f64>,
    /// alpha of the double-sphere or extended-unified model ([0, 1]).
    #[arg(long, allow_negative_numbers = true)]
    pub alpha: Option<f64>,
    /// beta of the extended-unified model (> 0).
    #[arg(long, allow_negative_numbers = true)]
    pub beta: Option<f64>,
    /// Distance between the two cameras along the rig's x axis, metres.
    #[arg(long, default_value_t = defaults::BASELINE_M)]
    pub baseline: f64,
    /// Toe-in of the right camera, degrees (its optical axis turned towards the left camera's;
    /// 0 = parallel axes). Makes the pair unrectified: no disparity.exr is written.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub toe_in: f64,
    /// Roll of the right camera about its optical axis, degrees (0 = aligned rows).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub roll: f64,
}

impl RigArgs {
    /// The fisheye model `--camera` names with its parameters, refusing parameter flags it
    /// does not take and asking for the ones it needs.
    fn projection(&self) -> anyhow::Result<Projection> {
        let kind = self.camera;
        let need = |value: Option<f64>, flag: &str| {
            value.with_context(|| format!("--camera {} needs --{flag}", kind.flag()))
        };
        let takes = |flag: &str| match flag {
            "xi" => matches!(kind, CameraKind::DoubleSphere | CameraKind::Unified),
            "alpha" => matches!(kind, CameraKind::DoubleSphere | CameraKind::ExtendedUnified),
            "beta" => matches!(kind, CameraKind::ExtendedUnified),
            _ => matches!(kind, CameraKind::KannalaBrandt | CameraKind::Unified),
        };
        for (flag, given) in [
            ("xi", self.xi.is_some()),
            ("alpha", self.alpha.is_some()),
            ("beta", self.beta.is_some()),
            ("distortion", self.distortion.is_some()),
        ] {
            if given && !takes(flag) {
                bail!("--{flag} does not apply to --camera {}", kind.flag());
            }
        }
        Ok(match kind {
            CameraKind::Pinhole => Projection::Pinhole,
            CameraKind::Fisheye => Projection::Equidistant,
            CameraKind::KannalaBrandt => Projection::KannalaBrandt {
                k: self
                    .distortion
                    .context("--camera kannala-brandt needs --distortion k1,k2,k3,k4")?,
            },
            CameraKind::Equisolid => Projection::Equisolid,
            CameraKind::Stereographic => Projection::Stereographic,
            CameraKind::Orthographic => Projection::Orthographic,
            CameraKind::DoubleSphere => Projection::DoubleSphere {
                xi: need(self.xi, "xi")?,
                alpha: need(self.alpha, "alpha")?,
            },
            CameraKind::Unified => {
                let [k1, k2, p1, p2] = self.distortion.unwrap_or([0.0; 4]);
                Projection::Unified {
                    xi: need(self.xi, "xi")?,
                    k: [k1, k2],
                    p: [p1, p2],
                }
            }
            CameraKind::ExtendedUnified => Projection::ExtendedUnified {
                alpha: need(self.alpha, "alpha")?,
                beta: need(self.beta, "beta")?,
            },
        })
    }

    /// Builds the rig, checking that the flags fit the model.
    pub fn rig(&self) -> anyhow::Result<StereoRig> {
        let Size(w, h) = self.size;
        let lens = self.projection()?;
        let camera = CameraSpec {
            lens,
            size: [w, h],
            fov_deg: Some(if lens == Projection::Pinhole {
                self.hfov
            } else {
                self.fov
            }),
            intrinsics: self.intrinsics,
        }
        .camera()?;
        if !(self.baseline.is_finite() && self.baseline > 0.0) {
            bail!(
                "--baseline must be a positive number of metres, got {}",
                self.baseline
            );
        }
        for (flag, value) in [("--toe-in", self.toe_in), ("--roll", self.roll)] {
            if !(value.is_finite() && value.abs() <= defaults::MAX_REFERENCE_TURN_DEG) {
                bail!(
                    "{flag} must be a number of degrees within +-{}, got {value} (a rig turned \
                     further shares little of its two views)",
                    defaults::MAX_REFERENCE_TURN_DEG
                );
            }
        }
        let rotation = RigRotation {
            toe_in_deg: self.toe_in,
            pitch_deg: 0.0,
            roll_deg: self.roll,
        };
        Ok(StereoRig::new(camera, self.baseline).with_rotation(rotation))
    }
}

/// Arguments of `chi render`.
#[derive(Args, Clone, Debug)]
pub struct RenderArgs {
    /// glTF (.gltf or .glb) scene.
    #[arg(long)]
    pub scene: PathBuf,
    #[command(flatten)]
    pub rig: RigArgs,
    /// Rig file (TOML or JSON, e.g. scenes/rigs/surround-view.toml): N cameras, each with its
    /// own lens, size and pose on the rig, and the stereo pairs; instead of the camera and
    /// baseline flags above. See docs/dataset-format.md.
    #[arg(long = "rig", value_name = "FILE", conflicts_with_all = [
        "camera", "size", "fov", "hfov", "intrinsics", "distortion", "xi", "alpha", "beta",
        "baseline", "toe_in", "roll",
    ])]
    pub rig_file: Option<PathBuf>,
    /// Number of frames.
    #[arg(long, default_value_t = 1)]
    pub frames: usize,
    /// Colour samples per pixel (ground truth always uses the pixel centre).
    #[arg(long, default_value_t = defaults::SPP)]
    pub spp: u32,
    /// Seed of poses and sample jitter: same seed, same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where poses come from.
    #[arg(long, value_enum, default_value = "random")]
    pub pose: PoseKind,
    /// Name of the camera node for --pose camera (default: cycle through all).
    #[arg(long)]
    pub camera_node: Option<String>,
    /// Eye and target ex,ey,ez,tx,ty,tz in world metres for --pose look-at.
    #[arg(long, value_parser = floats::<6>)]
    pub look_at: Option<[f64; 6]>,
    /// Points x,y,z;x,y,z;... (world metres, at least 2) for --pose path: a centripetal
    /// Catmull-Rom spline through them.
    #[arg(long, value_parser = waypoints, allow_hyphen_values = true)]
    pub waypoints: Option<Waypoints>,
    /// Minimum distance from random camera positions to geometry, metres.
    #[arg(long, default_value_t = defaults::CLEARANCE_M)]
    pub clearance: f64,
    /// Largest random pitch, degrees.
    #[arg(long, default_value_t = defaults::MAX_PITCH_DEG)]
    pub max_pitch: f64,
    /// Largest random roll, degrees.
    #[arg(long, default_value_t = defaults::MAX_ROLL_DEG)]
    pub max_roll: f64,
    /// Direction towards the sun x,y,z (world, y up).
    #[arg(long, value_parser = floats::<3>)]
    pub sun_direction: Option<[f64; 3]>,
    /// Materials, environment light and sensor effects.
    #[command(flatten)]
    pub look: LookArgs,
    /// Render only frames with index % n == i ("i/n"); merge shards with `chi dataset merge`.
    #[arg(long, default_value = "0/1")]
    pub shard: Shard,
    /// Also write each view's forward optical flow, scene flow and visibility mask to the next
    /// frame (flow.exr, scene_flow.exr, flow_valid.png); meant for sequences such as
    /// `--pose look-at` orbits.
    #[arg(long)]
    pub flow: bool,
    /// Frames per second of the sequence: the manifest gives frame k the timestamp k / FPS
    /// seconds (for --pose path and look-at sequences).
    #[arg(long, allow_negative_numbers = true)]
    pub fps: Option<f64>,
    /// Output folder; re-running the same command resumes it.
    #[arg(long)]
    pub out: PathBuf,
}

/// How the colour images look: materials, soft shadows, environment light and sensor
/// effects (none of them changes the ground truth).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct LookArgs {
    /// Angular diameter of the sun in degrees: 0 casts hard shadows, more casts soft shadows
    /// from a disc of that size (the real sun: 0.53).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub sun_angle: f64,
    /// How materials are read: base-color (Lambertian base colour, chi's default) or pbr (glTF
    /// metallic-roughness with the glTF BRDF, normal maps and emission).
    #[arg(long, value_enum, default_value = "base-color")]
    pub materials: MaterialsArg,
    /// Equirectangular HDR environment map (float EXR, R G B, width = 2 x height; +y up, the
    /// centre column along +x, as Blender and three.js lay maps out): rays that miss see it, and
    /// it lights the scene in place of the ambient term (occluded; one direction a colour
    /// sample).
    #[arg(long)]
    pub environment: Option<PathBuf>,
    /// Multiplies the environment map's radiance.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub environment_strength: f64,
    /// Sensor exposure in stops (colour images only; ground truth stays exact).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub exposure: f64,
    /// Vignetting strength in [0, 1]: 1 is a thin lens's cos^4 fall-off (colour images only).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub vignetting: f64,
    /// Standard deviation of Gaussian read noise in linear units (colour images only).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub read_noise: f64,
    /// Shot-noise gain: noise variance grows by GAIN x linear value (colour images only).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub shot_noise: f64,
}

impl Default for LookArgs {
    /// The flags' defaults: chi's images as they always were.
    fn default() -> Self {
        Self {
            sun_angle: 0.0,
            materials: MaterialsArg::BaseColor,
            environment: None,
            environment_strength: 1.0,
            exposure: 0.0,
            vignetting: 0.0,
            read_noise: 0.0,
            shot_noise: 0.0,
        }
    }
}

impl LookArgs {
    /// Checks the values and builds the lighting (on `lighting`) and the sensor.
    fn apply(&self, lighting: Lighting) -> anyhow::Result<(Lighting, Sensor)> {
        if !(0.0..=30.0).contains(&self.sun_angle) {
            bail!("--sun-angle {} must lie in [0, 30] degrees", self.sun_angle);
        }
        if self.environment.is_none() && self.environment_strength != 1.0 {
            bail!("--environment-strength needs --environment FILE.exr (the map it scales)");
        }
        if !(self.environment_strength >= 0.0 && self.environment_strength.is_finite()) {
            bail!(
                "--environment-strength {} must be finite and at least 0",
                self.environment_strength
            );
        }
        if !self.exposure.is_finite() || self.exposure.abs() > 20.0 {
            bail!("--exposure {} must lie in [-20, 20] stops", self.exposure);
        }
        if !(0.0..=1.0).contains(&self.vignetting) {
            bail!("--vignetting {} must lie in [0, 1]", self.vignetting);
        }
        for (flag, value) in [
            ("--read-noise", self.read_noise),
            ("--shot-noise", self.shot_noise),
        ] {
            if !(value >= 0.0 && value.is_finite()) {
                bail!("{flag} {value} must be finite and at least 0");
            }
        }
        let lighting = Lighting {
            sun_angle_deg: self.sun_angle,
            materials: match self.materials {
                MaterialsArg::BaseColor => MaterialModel::BaseColor,
                MaterialsArg::Pbr => MaterialModel::Pbr,
            },
            environment: self
                .environment
                .as_ref()
                .map(|path| EnvironmentSource::new(path, self.environment_strength))
                .transpose()?,
            ..lighting
        };
        let sensor = Sensor {
            exposure_ev: self.exposure,
            vignetting: self.vignetting,
            read_noise: self.read_noise,
            shot_noise: self.shot_noise,
        };
        Ok((lighting, sensor))
    }
}

/// `--materials`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MaterialsArg {
    /// Base colour, Lambertian.
    BaseColor,
    /// glTF metallic-roughness.
    Pbr,
}

impl RenderArgs {
    fn job(&self) -> anyhow::Result<RenderJob> {
        if self.frames == 0 {
            bail!("--frames must be at least 1");
        }
        if self.spp == 0 {
            bail!("--spp must be at least 1");
        }
        let rig = match &self.rig_file {
            Some(path) => load_rig_file(path)?,
            None => Rig::from_stereo(&self.rig.rig()?),
        };
        // a frame's buffers hold every view: at most two views' worth of MAX_PIXELS
        let pixels: u64 = rig
            .cameras
            .iter()
            .map(|c| c.camera.width as u64 * c.camera.height as u64)
            .sum();
        if pixels > 2 * defaults::MAX_PIXELS {
            let what = match &self.rig_file {
                Some(path) => format!(
                    "rig file {}: its {} views are {:.0} megapixels per frame",
                    path.display(),
                    rig.cameras.len(),
                    pixels as f64 / 1e6
                ),
                None => {
                    let Size(w, h) = self.rig.size;
                    format!(
                        "--size {w}x{h} is {:.0} megapixels per view",
                        pixels as f64 / 2e6
                    )
                }
            };
            bail!(
                "{what}; chi renders at most {:.0} per view of a pair (e.g. 8192x8192; {:.0} per \
                 frame), since a frame's buffers take about {} bytes per pixel in memory",
                defaults::MAX_PIXELS as f64 / 1e6,
                2.0 * defaults::MAX_PIXELS as f64 / 1e6,
                defaults::BYTES_PER_PIXEL
            );
        }
        if !(self.clearance >= 0.0 && self.clearance.is_finite()) {
            bail!(
                "--clearance {} must be a distance of at least 0 metres",
                self.clearance
            );
        }
        if !(0.0..=90.0).contains(&self.max_pitch) {
            bail!("--max-pitch {} must lie in [0, 90] degrees", self.max_pitch);
        }
        if !(0.0..=180.0).contains(&self.max_roll) {
            bail!("--max-roll {} must lie in [0, 180] degrees", self.max_roll);
        }
        if let Some(d) = self.sun_direction {
            let length = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if !(length > 0.0 && length.is_finite()) {
                bail!(
                    "--sun-direction {},{},{} must be a non-zero, finite direction",
                    d[0],
                    d[1],
                    d[2]
                );
            }
        }
        if self.look_at.is_some() && !matches!(self.pose, PoseKind::LookAt) {
            bail!("--look-at needs --pose look-at");
        }
        if self.waypoints.is_some() && !matches!(self.pose, PoseKind::Path) {
            bail!("--waypoints needs --pose path");
        }
        if let Some(fps) = self.fps.filter(|f| !(f.is_finite() && *f > 0.0)) {
            bail!("--fps {fps} must be a positive number of frames per second");
        }
        let poses = match self.pose {
            PoseKind::Random => PoseSource::Random {
                clearance: self.clearance,
                max_pitch_deg: self.max_pitch,
                max_roll_deg: self.max_roll,
            },
            PoseKind::Camera => PoseSource::CameraNode {
                name: self.camera_node.clone(),
            },
            PoseKind::LookAt => {
                let v = self
                    .look_at
                    .context("--pose look-at needs --look-at ex,ey,ez,tx,ty,tz")?;
                PoseSource::LookAt {
                    eye: [v[0], v[1], v[2]],
                    target: [v[3], v[4], v[5]],
                }
            }
            PoseKind::Path => PoseSource::Path {
                waypoints: self
                    .waypoints
                    .clone()
                    .context("--pose path needs --waypoints x,y,z;x,y,z;...")?
                    .0,
            },
            PoseKind::Drive => PoseSource::Drive,
        };
        let mut lighting = Lighting::default();
        if let Some(d) = self.sun_direction {
            lighting.sun_direction = d;
        }
        let (lighting, sensor) = self.look.apply(lighting)?;
        Ok(RenderJob {
            scene: self.scene.clone(),
            rig,
            frames: self.frames,
            sampling: Sampling {
                spp: self.spp,
                seed: self.seed,
            },
            lighting,
            sensor,
            poses,
            out: self.out.clone(),
            shard: self.shard,
            flow: self.flow,
            fps: self.fps,
        })
    }
}

/// Reads a rig file: TOML (`.toml`) or JSON (`.json`) holding a [`RigSpec`].
pub fn load_rig_file(path: &std::path::Path) -> anyhow::Result<Rig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the rig file {}", path.display()))?;
    let spec: RigSpec = match path.extension().and_then(|e| e.to_str()) {
        Some("toml") => toml::from_str(&text).map_err(anyhow::Error::from),
        Some("json") => serde_json::from_str(&text).map_err(anyhow::Error::from),
        _ => bail!(
            "rig file {}: name it .toml or .json (the format it is written in)",
            path.display()
        ),
    }
    .with_context(|| {
        format!(
            "rig file {} is not a rig (see docs/dataset-format.md)",
            path.display()
        )
    })?;
    spec.build()
        .with_context(|| format!("rig file {}", path.display()))
}

/// Runs `chi render`, printing a summary line.
pub fn run(args: RenderArgs) -> anyhow::Result<()> {
    let job = args.job()?;
    let bar = progress::bar("render");
    let start = std::time::Instant::now();
    let report = job::run(&job, &bar)?;
    bar.finish_and_clear();
    println!(
        "{}: rendered {} frames in {:.1} s ({} already done, {} in the dataset)",
        job.out.display(),
        report.rendered,
        start.elapsed().as_secs_f64(),
        report.skipped,
        report.total
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        look: LookArgs,
    }

    #[test]
    fn the_look_default_is_what_the_flags_default_to() {
        // `chi demo` builds its render arguments from LookArgs::default()
        assert_eq!(Flags::parse_from(["chi"]).look, LookArgs::default());
    }
}

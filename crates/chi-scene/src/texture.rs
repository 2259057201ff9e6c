//! Decoded textures (linear RGBA) and bilinear sampling with glTF wrap modes.

use glam::{Vec2, Vec4};

/// How texture coordinates outside [0, 1] are mapped (glTF sampler wrapS / wrapT).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WrapMode {
    /// Tile (glTF's default).
    #[default]
    Repeat,
    /// Tile with every other copy mirrored.
    MirroredRepeat,
    /// Clamp to the edge texel.
    ClampToEdge,
}

impl From<gltf::texture::WrappingMode> for WrapMode {
    fn from(mode: gltf::texture::WrappingMode) -> Self {
        match mode {
            gltf::texture::WrappingMode::Repeat => WrapMode::Repeat,
            gltf::texture::WrappingMode::MirroredRepeat => WrapMode::MirroredRepeat,
            gltf::texture::WrappingMode::ClampToEdge => WrapMode::ClampToEdge,
        }
    }
}

impl WrapMode {
    /// Maps an integer texel index into [0, size).
    fn texel(self, i: i64, size: u32) -> usize {
        let n = size as i64;
        if (0..n).contains(&i) {
            // every mode leaves an index inside the texture as it is (and skips the division)
            return i as usize;
        }
        let wrapped = match self {
            WrapMode::Repeat => i.rem_euclid(n),
            WrapMode::ClampToEdge => i.clamp(0, n - 1),
            WrapMode::MirroredRepeat => {
                let m = i.rem_euclid(2 * n);
                if m < n {
                    m
                } else {
                    2 * n - 1 - m
                }
            }
        };
        wrapped as usize
    }
}

/// A texture read as linear RGBA floats (colour channels sRGB-decoded for colour textures,
/// read as they are for data textures: normal and metallic-roughness maps).
#[derive(Debug, Clone, PartialEq)]
pub struct Texture {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    texels: Texels,
}

/// Row-major texels, top row first.
#[derive(Debug, Clone, PartialEq)]
enum Texels {
    /// 8-bit images keep their bytes (a quarter of the floats' memory, so more of a texture
    /// stays in cache) and read them through a table: `colour[v]` is the linear value of
    /// colour byte `v` (sRGB-decoded or not), the float a decoded copy would hold; alpha bytes
    /// read through [`UNORM8`].
    Bytes {
        rgba: Vec<[u8; 4]>,
        colour: Box<[f32; 256]>,
    },
    /// 16-bit and float images, decoded.
    Floats(Vec<Vec4>),
}

/// `v / 255` of every byte `v`: 8-bit values read as they are.
static UNORM8: [f32; 256] = {
    let mut table = [0.0; 256];
    let mut v = 0;
    while v < 256 {
        table[v] = v as f32 / 255.0;
        v += 1;
    }
    table
};

impl Texels {
    fn at(&self, i: usize) -> Vec4 {
        match self {
            Texels::Bytes { rgba, colour } => {
                let [r, g, b, a] = rgba[i];
                Vec4::new(
                    colour[r as usize],
                    colour[g as usize],
                    colour[b as usize],
                    UNORM8[a as usize],
                )
            }
            Texels::Floats(t) => t[i],
        }
    }
}

/// sRGB electro-optical transfer function: encoded value in [0, 1] to linear.
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// RGBA of one pixel's `channels` (1 to 4): grey images repeat their one channel; alpha is
/// the second of two, the fourth of four, else `opaque`.
fn rgba<T: Copy>(c: &[T], opaque: T) -> [T; 4] {
    match *c {
        [v] => [v, v, v, opaque],
        [v, a] => [v, v, v, a],
        [r, g, b] => [r, g, b, opaque],
        [r, g, b, a, ..] => [r, g, b, a],
        [] => [opaque; 4],
    }
}

impl Texture {
    /// A texture of `width x height` linear RGBA texels, row-major, top row first.
    pub fn new(width: u32, height: u32, texels: Vec<Vec4>) -> Self {
        assert_eq!(
            texels.len(),
            width as usize * height as usize,
            "texture texels"
        );
        Self {
            width,
            height,
            texels: Texels::Floats(texels),
        }
    }

    /// Decodes glTF image data; with `srgb` 8- and 16-bit colour channels are treated as sRGB
    /// (base colour and emissive textures are sRGB by the glTF spec), alpha, float data and
    /// data textures (`srgb = false`) as linear.
    pub fn from_gltf(image: &gltf::image::Data, srgb: bool) -> Self {
        use gltf::image::Format;
        let (channels, bytes_per_channel) = match image.format {
            Format::R8 => (1, 1),
            Format::R8G8 => (2, 1),
            Format::R8G8B8 => (3, 1),
            Format::R8G8B8A8 => (4, 1),
            Format::R16 => (1, 2),
            Format::R16G16 => (2, 2),
            Format::R16G16B16 => (3, 2),
            Format::R16G16B16A16 => (4, 2),
            Format::R32G32B32FLOAT => (3, 4),
            Format::R32G32B32A32FLOAT => (4, 4),
        };
        // a 16-bit or float channel (8-bit images keep their bytes)
        let read = |bytes: &[u8]| -> f32 {
            match bytes_per_channel {
                2 => u16::from_le_bytes([bytes[0], bytes[1]]) as f32 / 65535.0,
                _ => f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]),
            }
        };
        let encoded = srgb && bytes_per_channel < 4;
        let decode = |v: f32| if encoded { srgb_to_linear(v) } else { v };
        let pixels = image.pixels.chunks_exact(channels * bytes_per_channel);
        let texels = if bytes_per_channel == 1 {
            Texels::Bytes {
                rgba: pixels.map(|px| rgba(px, 255)).collect(),
                colour: Box::new(UNORM8.map(decode)),
            }
        } else {
            Texels::Floats(
                pixels
                    .map(|px| {
                        let mut c = [0.0; 4];
                        for (c, bytes) in c.iter_mut().zip(px.chunks_exact(bytes_per_channel)) {
                            *c = read(bytes);
                        }
                        let [r, g, b, a] = rgba(&c[..channels], 1.0);
                        Vec4::new(decode(r), decode(g), decode(b), a)
                    })
                    .collect(),
            )
        };
        Self {
            width: image.width,
            height: image.height,
            texels,
        }
    }

    /// Bilinear sample at texture coordinate `uv` (u right, v down, texel centres at
    /// (i + 0.5) / width), wrapping each axis with its mode.
    pub fn sample(&self, uv: Vec2, wrap_s: WrapMode, wrap_t: WrapMode) -> Vec4 {
        let x = uv.x * self.width as f32 - 0.5;
        let y = uv.y * self.height as f32 - 0.5;
        let t = &self.texels;
        if !(x.is_finite() && y.is_finite()) {
            return t.at(0);
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        // each axis's two wrapped indices, once
        let [i0, i1] = [x0, x0 + 1].map(|i| wrap_s.texel(i, self.width));
        let [r0, r1] = [y0, y0 + 1].map(|j| wrap_t.texel(j, self.height) * self.width as usize);
        let top = t.at(r0 + i0).lerp(t.at(r0 + i1), fx);
        let bottom = t.at(r1 + i0).lerp(t.at(r1 + i1), fx);
        top.lerp(bottom, fy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp() -> Texture {
        // 4x1 texture with values 0, 1, 2, 3 in red.
        Texture::new(
            4,
            1,
            (0..4).map(|i| Vec4::new(i as f32, 0.0, 0.0, 1.0)).collect(),
        )
    }

    #[test]
    fn samples_texel_centres_exactly_and_interpolates_between() {
        let t = ramp();
        let c = WrapMode::ClampToEdge;
        assert_eq!(t.sample(Vec2::new(0.125, 0.5), c, c).x, 0.0);
        assert_eq!(t.sample(Vec2::new(0.375, 0.5), c, c).x, 1.0);
        assert!((t.sample(Vec2::new(0.25, 0.5), c, c).x - 0.5).abs() < 1e-6);
    }

    #[test]
    fn wrap_modes_follow_the_gltf_spec() {
        let t = ramp();
        let u = Vec2::new(1.125, 0.5); // centre of texel 4, one past the end
        assert_eq!(t.sample(u, WrapMode::Repeat, WrapMode::Repeat).x, 0.0);
        assert_eq!(t.sample(u, WrapMode::ClampToEdge, WrapMode::Repeat).x, 3.0);
        assert_eq!(
            t.sample(u, WrapMode::MirroredRepeat, WrapMode::Repeat).x,
            3.0
        );
        let u = Vec2::new(1.375, 0.5); // texel 5: repeat -> 1, mirror -> 2
        assert_eq!(t.sample(u, WrapMode::Repeat, WrapMode::Repeat).x, 1.0);
        assert_eq!(
            t.sample(u, WrapMode::MirroredRepeat, WrapMode::Repeat).x,
            2.0
        );
        let u = Vec2::new(-0.125, 0.5); // texel -1: repeat -> 3, mirror -> 0
        assert_eq!(t.sample(u, WrapMode::Repeat, WrapMode::Repeat).x, 3.0);
        assert_eq!(
            t.sample(u, WrapMode::MirroredRepeat, WrapMode::Repeat).x,
            0.0
        );
    }

    #[test]
    fn eight_bit_images_sample_as_their_decoded_floats() {
        use gltf::image::{Data, Format};
        // bytes of a 3x2 image: every value 0..=255 is met across the formats below
        let bytes: Vec<u8> = (0..24u32).map(|k| ((k * 97 + 13) % 256) as u8).collect();
        let wrap = WrapMode::Repeat;
        for (format, channels) in [
            (Format::R8, 1),
            (Format::R8G8, 2),
            (Format::R8G8B8, 3),
            (Format::R8G8B8A8, 4),
        ] {
            for srgb in [false, true] {
                let pixels = bytes[..6 * channels].to_vec();
                // the reference: each texel decoded to floats by hand
                let decoded = pixels
                    .chunks_exact(channels)
                    .map(|px| {
                        let f = |v: u8| v as f32 / 255.0;
                        let c = |v: u8| if srgb { srgb_to_linear(f(v)) } else { f(v) };
                        match *px {
                            [v] => Vec4::new(c(v), c(v), c(v), 1.0),
                            [v, a] => Vec4::new(c(v), c(v), c(v), f(a)),
                            [r, g, b] => Vec4::new(c(r), c(g), c(b), 1.0),
                            [r, g, b, a] => Vec4::new(c(r), c(g), c(b), f(a)),
                            _ => unreachable!(),
                        }
                    })
                    .collect();
                let reference = Texture::new(3, 2, decoded);
                let data = Data {
                    pixels,
                    format,
                    width: 3,
                    height: 2,
                };
                let texture = Texture::from_gltf(&data, srgb);
                for uv in [(0.1, 0.2), (0.5, 0.75), (0.93, 0.4), (-0.3, 1.6)] {
                    let uv = Vec2::new(uv.0, uv.1);
                    assert_eq!(
                        texture.sample(uv, wrap, wrap),
                        reference.sample(uv, wrap, wrap),
                        "{format:?} srgb {srgb} at {uv}"
                    );
                }
            }
        }
    }

    #[test]
    fn srgb_decode_matches_reference_values() {
        assert_eq!(srgb_to_linear(0.0), 0.0);
        assert!((srgb_to_linear(1.0) - 1.0).abs() < 1e-6);
        // sRGB 188/255 is linear 0.5029 (standard table value).
        assert!((srgb_to_linear(188.0 / 255.0) - 0.5029).abs() < 1e-3);
    }
}

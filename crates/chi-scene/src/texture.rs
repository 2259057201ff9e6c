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

/// A texture decoded to linear RGBA floats (colour channels sRGB-decoded for colour textures,
/// read as they are for data textures: normal and metallic-roughness maps).
#[derive(Debug, Clone, PartialEq)]
pub struct Texture {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// Row-major texels, top row first.
    pub texels: Vec<Vec4>,
}

/// sRGB electro-optical transfer function: encoded value in [0, 1] to linear.
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

impl Texture {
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
        let read = |bytes: &[u8]| -> f32 {
            match bytes_per_channel {
                1 => bytes[0] as f32 / 255.0,
                2 => u16::from_le_bytes([bytes[0], bytes[1]]) as f32 / 65535.0,
                _ => f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]),
            }
        };
        let encoded = srgb && bytes_per_channel < 4;
        let texels = image
            .pixels
            .chunks_exact(channels * bytes_per_channel)
            .map(|px| {
                let c: Vec<f32> = px.chunks_exact(bytes_per_channel).map(read).collect();
                let decode = |v: f32| if encoded { srgb_to_linear(v) } else { v };
                let (r, g, b) = match channels {
                    1 | 2 => (c[0], c[0], c[0]),
                    _ => (c[0], c[1], c[2]),
                };
                let a = match channels {
                    2 => c[1],
                    4 => c[3],
                    _ => 1.0,
                };
                Vec4::new(decode(r), decode(g), decode(b), a)
            })
            .collect();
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
        if !(x.is_finite() && y.is_finite()) {
            return self.texels[0];
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let at = |i: i64, j: i64| {
            self.texels
                [wrap_t.texel(j, self.height) * self.width as usize + wrap_s.texel(i, self.width)]
        };
        let top = at(x0, y0).lerp(at(x0 + 1, y0), fx);
        let bottom = at(x0, y0 + 1).lerp(at(x0 + 1, y0 + 1), fx);
        top.lerp(bottom, fy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp() -> Texture {
        // 4x1 texture with values 0, 1, 2, 3 in red.
        Texture {
            width: 4,
            height: 1,
            texels: (0..4).map(|i| Vec4::new(i as f32, 0.0, 0.0, 1.0)).collect(),
        }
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
    fn srgb_decode_matches_reference_values() {
        assert_eq!(srgb_to_linear(0.0), 0.0);
        assert!((srgb_to_linear(1.0) - 1.0).abs() < 1e-6);
        // sRGB 188/255 is linear 0.5029 (standard table value).
        assert!((srgb_to_linear(188.0 / 255.0) - 0.5029).abs() < 1e-3);
    }
}

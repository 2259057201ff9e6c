//! Materials: glTF base colour factor and texture, with KHR_texture_transform.

use glam::{Mat3, Vec2, Vec4};

use crate::{Texture, WrapMode};

/// A KHR_texture_transform as a 3x3 affine matrix: uv' = T * R * S * uv.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UvTransform(pub Mat3);

impl UvTransform {
    /// The identity transform.
    pub const IDENTITY: Self = UvTransform(Mat3::IDENTITY);

    /// Builds the transform from the extension's offset, rotation (radians) and scale, exactly as
    /// the extension's specification composes them.
    pub fn new(offset: [f32; 2], rotation: f32, scale: [f32; 2]) -> Self {
        let translation =
            Mat3::from_cols_array(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, offset[0], offset[1], 1.0]);
        let (s, c) = rotation.sin_cos();
        // (u, v) -> (c u + s v, -s u + c v): the direction the Khronos TextureTransformTest model
        // marks as correct (its green marker; the opposite direction hits its red marker).
        let rotation = Mat3::from_cols_array(&[c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]);
        let scale = Mat3::from_diagonal(glam::Vec3::new(scale[0], scale[1], 1.0));
        UvTransform(translation * rotation * scale)
    }

    /// Applies the transform to a texture coordinate.
    pub fn apply(&self, uv: Vec2) -> Vec2 {
        self.0.transform_point2(uv)
    }
}

/// A reference from a material to a texture with its sampler and coordinate set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TextureRef {
    /// Index into `Scene::textures`.
    pub texture: usize,
    /// Which texture coordinate set (0 or 1) the texture reads.
    pub tex_coord: usize,
    /// Horizontal wrap mode.
    pub wrap_s: WrapMode,
    /// Vertical wrap mode.
    pub wrap_t: WrapMode,
    /// KHR_texture_transform (identity when absent).
    pub transform: UvTransform,
}

/// The part of a glTF material the renderer uses: base colour.
#[derive(Debug, Clone, PartialEq)]
pub struct Material {
    /// Name from the file, if any.
    pub name: Option<String>,
    /// Linear RGBA base colour factor.
    pub base_color_factor: Vec4,
    /// Base colour texture, if any.
    pub base_color_texture: Option<TextureRef>,
}

impl Default for Material {
    /// glTF's default material: white, untextured.
    fn default() -> Self {
        Self {
            name: None,
            base_color_factor: Vec4::ONE,
            base_color_texture: None,
        }
    }
}

impl Material {
    /// Linear base colour at a surface point: factor x texture(uv) x vertex colour.
    pub fn base_color(&self, uv: [Vec2; 2], vertex_color: Vec4, textures: &[Texture]) -> Vec4 {
        let texel = self.base_color_texture.map_or(Vec4::ONE, |t| {
            let coordinate = t.transform.apply(uv[t.tex_coord.min(1)]);
            textures[t.texture].sample(coordinate, t.wrap_s, t.wrap_t)
        });
        self.base_color_factor * texel * vertex_color
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texture_transform_matches_hand_computed_values() {
        // Offset only.
        let t = UvTransform::new([0.5, 0.0], 0.0, [1.0, 1.0]);
        assert_eq!(t.apply(Vec2::new(0.25, 0.25)), Vec2::new(0.75, 0.25));
        // Scale then offset: (0.2 * 2 + 0.1, 0.3 * 3 + 0.2).
        let t = UvTransform::new([0.1, 0.2], 0.0, [2.0, 3.0]);
        assert!((t.apply(Vec2::new(0.2, 0.3)) - Vec2::new(0.5, 1.1)).length() < 1e-6);
        // Rotation by 90 degrees: (u, v) -> (c u + s v, -s u + c v) = (v, -u).
        let t = UvTransform::new([0.0, 0.0], std::f32::consts::FRAC_PI_2, [1.0, 1.0]);
        assert!((t.apply(Vec2::new(1.0, 0.0)) - Vec2::new(0.0, -1.0)).length() < 1e-6);
        assert!((t.apply(Vec2::new(0.0, 1.0)) - Vec2::new(1.0, 0.0)).length() < 1e-6);
    }
}

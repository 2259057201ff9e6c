//! Materials: glTF metallic-roughness (base colour, metalness and roughness, each a factor times
//! an optional texture), normal maps, emission (with KHR_materials_emissive_strength), alpha
//! masks, and KHR_texture_transform on every texture but normal maps (the gltf crate does not
//! expose the extension there).

use glam::{Mat3, Vec2, Vec3, Vec4};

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

impl TextureRef {
    /// The texel at a surface point with texture coordinate sets `uv`.
    pub fn sample(&self, uv: [Vec2; 2], textures: &[Texture]) -> Vec4 {
        let coordinate = self.transform.apply(uv[self.tex_coord.min(1)]);
        textures[self.texture].sample(coordinate, self.wrap_s, self.wrap_t)
    }
}

/// A tangent-space normal map (glTF `normalTexture`, linear data).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalMap {
    /// The texture (R, G, B = tangent, bitangent, normal, each `2 v - 1`).
    pub texture: TextureRef,
    /// Scales the map's tangent and bitangent components.
    pub scale: f32,
}

/// The part of a glTF material the renderer uses.
#[derive(Debug, Clone, PartialEq)]
pub struct Material {
    /// Name from the file, if any.
    pub name: Option<String>,
    /// Linear RGBA base colour factor.
    pub base_color_factor: Vec4,
    /// Base colour texture (sRGB), if any.
    pub base_color_texture: Option<TextureRef>,
    /// Metalness factor in [0, 1] (glTF default 1).
    pub metallic_factor: f32,
    /// Perceptual roughness factor in [0, 1] (glTF default 1).
    pub roughness_factor: f32,
    /// Metalness in B, roughness in G (linear data), multiplying the factors.
    pub metallic_roughness_texture: Option<TextureRef>,
    /// Tangent-space normal map, if any.
    pub normal_texture: Option<NormalMap>,
    /// Linear emitted radiance factor, times KHR_materials_emissive_strength.
    pub emissive_factor: Vec3,
    /// Emissive texture (sRGB), multiplying the factor.
    pub emissive_texture: Option<TextureRef>,
    /// With glTF `alphaMode: MASK`, the cutoff: the surface exists only where the base
    /// colour's alpha is at least this (`None`: opaque; `BLEND` is read as opaque).
    pub alpha_cutoff: Option<f32>,
}

impl Default for Material {
    /// glTF's default material: white, untextured, metallic 1, roughness 1, no emission.
    fn default() -> Self {
        Self {
            name: None,
            base_color_factor: Vec4::ONE,
            base_color_texture: None,
            metallic_factor: 1.0,
            roughness_factor: 1.0,
            metallic_roughness_texture: None,
            normal_texture: None,
            emissive_factor: Vec3::ZERO,
            emissive_texture: None,
            alpha_cutoff: None,
        }
    }
}

impl Material {
    /// Linear base colour at a surface point: factor x texture(uv) x vertex colour.
    pub fn base_color(&self, uv: [Vec2; 2], vertex_color: Vec4, textures: &[Texture]) -> Vec4 {
        let texel = self
            .base_color_texture
            .map_or(Vec4::ONE, |t| t.sample(uv, textures));
        self.base_color_factor * texel * vertex_color
    }

    /// `(metalness, perceptual roughness)` at a surface point, each in [0, 1].
    pub fn metallic_roughness(&self, uv: [Vec2; 2], textures: &[Texture]) -> (f32, f32) {
        let texel = self
            .metallic_roughness_texture
            .map_or(Vec4::ONE, |t| t.sample(uv, textures));
        (
            (self.metallic_factor * texel.z).clamp(0.0, 1.0),
            (self.roughness_factor * texel.y).clamp(0.0, 1.0),
        )
    }

    /// Linear emitted radiance at a surface point.
    pub fn emission(&self, uv: [Vec2; 2], textures: &[Texture]) -> Vec3 {
        if self.emissive_factor == Vec3::ZERO {
            return Vec3::ZERO;
        }
        let texel = self
            .emissive_texture
            .map_or(Vec4::ONE, |t| t.sample(uv, textures));
        self.emissive_factor * texel.truncate()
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

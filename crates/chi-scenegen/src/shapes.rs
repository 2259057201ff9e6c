//! Placed primitives (boxes, cylinders, spheres, quads) and axis-aligned bounds.

use glam::{Quat, Vec2, Vec3};

/// An axis-aligned box in world space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Aabb {
    /// Smallest corner.
    pub min: Vec3,
    /// Largest corner.
    pub max: Vec3,
}

impl Aabb {
    /// The box spanned by two corners.
    pub fn new(min: Vec3, max: Vec3) -> Self {
        Self { min, max }
    }

    /// This box grown by `margin` on every side.
    pub fn expanded(self, margin: f32) -> Self {
        Self::new(
            self.min - Vec3::splat(margin),
            self.max + Vec3::splat(margin),
        )
    }

    /// Whether the interiors of the two boxes overlap (touching faces do not count).
    pub fn overlaps(&self, other: &Aabb) -> bool {
        self.min.cmplt(other.max).all() && other.min.cmplt(self.max).all()
    }

    /// Whether `other` lies entirely inside this box.
    pub fn contains(&self, other: &Aabb) -> bool {
        self.min.cmple(other.min).all() && other.max.cmple(self.max).all()
    }

    /// The smallest box containing both.
    pub fn union(&self, other: &Aabb) -> Aabb {
        Aabb::new(self.min.min(other.min), self.max.max(other.max))
    }
}

/// A primitive in its local frame, centred on the origin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Shape {
    /// A rectangle in the local xz-plane facing +y, `size` along x and z.
    Quad { size: Vec2 },
    /// A closed box with the given edge lengths.
    Cuboid { size: Vec3 },
    /// A closed cylinder around the local y axis.
    Cylinder { radius: f32, height: f32 },
    /// A sphere.
    Sphere { radius: f32 },
}

impl Shape {
    /// Half the extent of the local bounding box.
    fn half_extent(&self) -> Vec3 {
        match *self {
            Shape::Quad { size } => Vec3::new(size.x, 0.0, size.y) * 0.5,
            Shape::Cuboid { size } => size * 0.5,
            Shape::Cylinder { radius, height } => Vec3::new(radius, height * 0.5, radius),
            Shape::Sphere { radius } => Vec3::splat(radius),
        }
    }
}

/// A primitive with its pose, material and texture scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Placed {
    /// The primitive in its local frame.
    pub shape: Shape,
    /// Rotation from the local frame to the world.
    pub rotation: Quat,
    /// World position of the local origin.
    pub translation: Vec3,
    /// Index into the scene's materials.
    pub material: usize,
    /// Metres of surface covered by one texture repeat.
    pub metres_per_repeat: f32,
    /// The object it is part of ([`crate::draft::SceneDraft::add_object`]: one glTF node and
    /// one instance each); `None` for the layout, whose primitives are grouped by material.
    pub object: Option<usize>,
}

impl Placed {
    /// An unrotated primitive at `translation`.
    pub fn at(shape: Shape, translation: Vec3, material: usize, metres_per_repeat: f32) -> Self {
        Self {
            shape,
            rotation: Quat::IDENTITY,
            translation,
            material,
            metres_per_repeat,
            object: None,
        }
    }

    /// The same primitive moved rigidly: rotated about the world origin, then translated.
    pub fn transformed(self, rotation: Quat, translation: Vec3) -> Self {
        Self {
            rotation: rotation * self.rotation,
            translation: rotation * self.translation + translation,
            ..self
        }
    }

    /// World-space bounds of the primitive (of its rotated local bounding box).
    pub fn bounds(&self) -> Aabb {
        let h = self.shape.half_extent();
        let axes = [
            self.rotation * Vec3::new(h.x, 0.0, 0.0),
            self.rotation * Vec3::new(0.0, h.y, 0.0),
            self.rotation * Vec3::new(0.0, 0.0, h.z),
        ];
        let reach = axes.iter().fold(Vec3::ZERO, |acc, a| acc + a.abs());
        Aabb::new(self.translation - reach, self.translation + reach)
    }

    /// Maps a local point to world space.
    pub fn point(&self, local: Vec3) -> Vec3 {
        self.rotation * local + self.translation
    }

    /// Maps a local direction to world space.
    pub fn direction(&self, local: Vec3) -> Vec3 {
        self.rotation * local
    }
}

/// Bounds of a group of primitives, `None` when the group is empty.
pub(crate) fn group_bounds(parts: &[Placed]) -> Option<Aabb> {
    parts.iter().map(Placed::bounds).reduce(|a, b| a.union(&b))
}

/// A group of primitives moved rigidly together.
pub(crate) fn transform_group(parts: &[Placed], rotation: Quat, translation: Vec3) -> Vec<Placed> {
    parts
        .iter()
        .map(|p| p.transformed(rotation, translation))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotated_bounds_cover_rotated_corners() {
        let p = Placed::at(
            Shape::Cuboid {
                size: Vec3::new(2.0, 1.0, 0.5),
            },
            Vec3::ZERO,
            0,
            1.0,
        )
        .transformed(
            Quat::from_rotation_y(0.7) * Quat::from_rotation_x(0.3),
            Vec3::new(1.0, 2.0, 3.0),
        );
        let b = p.bounds().expanded(1e-5);
        for i in 0..8 {
            let s = Vec3::new(
                if i & 1 == 0 { -1.0 } else { 1.0 },
                if i & 2 == 0 { -1.0 } else { 1.0 },
                if i & 4 == 0 { -1.0 } else { 1.0 },
            );
            let c = p.point(s * Vec3::new(1.0, 0.5, 0.25));
            assert!(b.contains(&Aabb::new(c, c)), "{c} outside {b:?}");
        }
    }

    #[test]
    fn overlap_excludes_touching() {
        let a = Aabb::new(Vec3::ZERO, Vec3::ONE);
        let b = Aabb::new(Vec3::new(1.0, 0.0, 0.0), Vec3::new(2.0, 1.0, 1.0));
        assert!(!a.overlaps(&b));
        assert!(a.overlaps(&b.expanded(0.1)));
    }
}

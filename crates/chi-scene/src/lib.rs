//! glTF 2.0 scene loading into flat triangle soups with materials, textures, cameras and lights.

//! Materials and light against hand-computed values and independent quadrature: the glTF BRDF
//! under the sun, emission, normal maps (and their tangent-frame convention), the environment
//! map's furnace test, occlusion and importance sampling, and the soft shadow of a sun disc.

mod common;

use chi_render::brdf::Surface;
use chi_render::{Environment, EnvironmentSource, Lighting, MaterialModel, Shader, Tracer};
use chi_scene::{Material, NormalMap, Scene, Texture, TextureRef, UvTransform, WrapMode};
use glam::{DVec3, Vec3, Vec4};

/// A 40 m white floor quad at y = 0 facing up (u along +x, v along -z), with `material`.
fn floor(material: Material, textures: Vec<Texture>) -> Scene {
    let mut b = common::Builder::default();
    b.quad(
        Vec3::new(-20.0, 0.0, 20.0),
        Vec3::new(40.0, 0.0, 0.0),
        Vec3::new(0.0, 0.0, -40.0),
    );
    let plain = b.plain();
    Scene::from_mesh(
        "floor",
        plain.vertices,
        plain.triangles,
        vec![material],
        textures,
    )
}

/// No sun, no ambient, no punctual light: only what a test adds.
fn dark() -> Lighting {
    Lighting {
        sun: 0.0,
        ambient: 0.0,
        ..Lighting::default()
    }
}

/// Radiance seen looking straight down at the floor point (x, 0, z) from 1 m above it.
fn seen(shader: &Shader, tracer: &Tracer, x: f64, z: f64, key: u64) -> Vec3 {
    let origin = DVec3::new(x, 1.0, z);
    let dir = DVec3::NEG_Y;
    shader.radiance(
        origin,
        dir,
        tracer.closest_hit(origin, dir, 0.0, f64::INFINITY),
        key,
        None,
    )
}

fn constant_environment(value: f32) -> Environment {
    Environment::new(8, 4, vec![Vec3::splat(value); 32], 1.0)
}

fn dielectric(base: f32, roughness: f32) -> Material {
    Material {
        base_color_factor: Vec4::new(base, base, base, 1.0),
        metallic_factor: 0.0,
        roughness_factor: roughness,
        ..Material::default()
    }
}

#[test]
fn the_pbr_floor_under_the_sun_returns_the_hand_computed_brdf() {
    // base 0.5, roughness 1, viewed and lit along the normal: (1 - 0.04) 0.5 + 0.04 / 4 = 0.49
    let scene = floor(dielectric(0.5, 1.0), vec![]);
    let tracer = Tracer::new(&scene);
    let lighting = Lighting {
        sun: 1.0,
        sun_direction: [0.0, 1.0, 0.0],
        materials: MaterialModel::Pbr,
        ..dark()
    };
    let shader = Shader::new(&scene, &tracer, lighting.clone());
    let c = seen(&shader, &tracer, 0.3, -0.2, 1);
    assert!((c - Vec3::splat(0.49)).abs().max_element() < 1e-5, "{c}");
    // the same material read as base colour only: Lambert, 0.5 x 1
    let lambert = Shader::new(
        &scene,
        &tracer,
        Lighting {
            materials: MaterialModel::BaseColor,
            ..lighting
        },
    );
    let c = seen(&lambert, &tracer, 0.3, -0.2, 1);
    assert!((c - Vec3::splat(0.5)).abs().max_element() < 1e-6, "{c}");
}

#[test]
fn emission_adds_its_radiance_in_the_pbr_model_only() {
    let material = Material {
        emissive_factor: Vec3::new(1.5, 0.5, 0.0),
        ..dielectric(0.5, 1.0)
    };
    let scene = floor(material, vec![]);
    let tracer = Tracer::new(&scene);
    let pbr = Shader::new(
        &scene,
        &tracer,
        Lighting {
            materials: MaterialModel::Pbr,
            ..dark()
        },
    );
    assert_eq!(seen(&pbr, &tracer, 0.0, 0.0, 3), Vec3::new(1.5, 0.5, 0.0));
    let lambert = Shader::new(&scene, &tracer, dark());
    assert_eq!(seen(&lambert, &tracer, 0.0, 0.0, 3), Vec3::ZERO);
}

/// A 2x2 normal map whose every texel encodes the tangent-space normal `t`.
fn constant_normal_map(t: Vec3) -> Texture {
    let texel = ((t.normalize() + Vec3::ONE) * 0.5).extend(1.0);
    Texture::new(2, 2, vec![texel; 4])
}

#[test]
fn a_normal_map_tilts_the_normal_towards_u_for_x_and_against_v_for_y() {
    // white Lambertian-like dielectric (roughness 1), sun 30 degrees off the floor normal
    let (s, c) = (0.5f32, 0.75f32.sqrt());
    let suns = [
        ("+x", [s as f64, c as f64, 0.0]),
        ("-x", [-s as f64, c as f64, 0.0]),
        ("+z", [0.0, c as f64, s as f64]),
        ("-z", [0.0, c as f64, -s as f64]),
    ];
    let brightness = |map: Option<Vec3>| -> Vec<f32> {
        let material = Material {
            normal_texture: map.map(|_| NormalMap {
                texture: TextureRef {
                    texture: 0,
                    tex_coord: 0,
                    wrap_s: WrapMode::Repeat,
                    wrap_t: WrapMode::Repeat,
                    transform: UvTransform::IDENTITY,
                },
                scale: 1.0,
            }),
            ..dielectric(1.0, 1.0)
        };
        let textures = map.map(constant_normal_map).into_iter().collect();
        let scene = floor(material, textures);
        let tracer = Tracer::new(&scene);
        suns.iter()
            .map(|(_, sun)| {
                let lighting = Lighting {
                    sun: 1.0,
                    sun_direction: *sun,
                    materials: MaterialModel::Pbr,
                    ..dark()
                };
                seen(
                    &Shader::new(&scene, &tracer, lighting),
                    &tracer,
                    0.1,
                    0.1,
                    0,
                )
                .x
            })
            .collect()
    };
    let flat = brightness(None);
    // without a map the four suns are symmetric
    assert!(flat.iter().all(|b| (b - flat[0]).abs() < 1e-5), "{flat:?}");
    // tangent +x in the map (u increases along +x on this floor) faces the +x sun
    let along_u = brightness(Some(Vec3::new(s, 0.0, c)));
    assert!(
        along_u[0] > 1.1 * flat[0] && along_u[1] < 0.8 * flat[1],
        "{along_u:?}"
    );
    // bitangent +y in the map is up on the texture: towards decreasing v, here +z
    let up = brightness(Some(Vec3::new(0.0, s, c)));
    assert!(up[2] > 1.1 * flat[2] && up[3] < 0.8 * flat[3], "{up:?}");
    // the +x sun meets the tilted normal head-on: the diffuse cosine is 1 instead of cos 30
    let sharp = (1.0 - 0.04) + 0.01;
    assert!(
        (along_u[0] - sharp).abs() < 0.03,
        "{} vs {sharp}",
        along_u[0]
    );
}

#[test]
fn a_white_lambertian_floor_in_a_constant_environment_returns_its_radiance() {
    // the furnace test: the estimate of a constant, unoccluded sky averages to the sky
    let scene = floor(dielectric(1.0, 1.0), vec![]);
    let tracer = Tracer::new(&scene);
    let env = constant_environment(0.7);
    let shader = Shader {
        environment: Some(&env),
        ..Shader::new(&scene, &tracer, dark())
    };
    let n = 20_000;
    let mean = (0..n)
        .map(|key| seen(&shader, &tracer, 0.3, 0.3, key).x as f64)
        .sum::<f64>()
        / n as f64;
    assert!((mean - 0.7).abs() < 0.005, "{mean}");
    // a ray that misses sees the map
    assert_eq!(
        shader.radiance(DVec3::ZERO, DVec3::Y, None, 0, None),
        Vec3::splat(0.7)
    );
}

#[test]
fn a_small_bright_source_in_the_map_is_found_by_the_maps_own_samples() {
    // a dim sky with one bright texel above the floor: the irradiance it gives, by quadrature
    // of the map's texels against the cosine, is what the estimate averages to, and drawing
    // directions from the map keeps the spread low (cosine samples alone rarely hit it)
    let (w, h) = (32, 16);
    let mut texels = vec![Vec3::splat(0.1); w * h];
    texels[3 * w + 20] = Vec3::splat(400.0);
    let env = Environment::new(w, h, texels, 1.0);
    let scene = floor(dielectric(1.0, 1.0), vec![]);
    let tracer = Tracer::new(&scene);
    let shader = Shader {
        environment: Some(&env),
        ..Shader::new(&scene, &tracer, dark())
    };
    // quadrature: (1 / pi) int L cos over the upper hemisphere
    let (nu, nv) = (1024, 512);
    let mut expected = 0.0;
    for i in 0..nv / 2 {
        let polar = (i as f64 + 0.5) / nv as f64 * std::f64::consts::PI;
        for j in 0..nu {
            let azimuth = ((j as f64 + 0.5) / nu as f64 - 0.5) * std::f64::consts::TAU;
            let d = DVec3::new(
                polar.sin() * azimuth.cos(),
                polar.cos(),
                polar.sin() * azimuth.sin(),
            );
            expected += env.radiance(d).x as f64 * polar.cos() * polar.sin();
        }
    }
    expected *= (std::f64::consts::PI / nv as f64) * (std::f64::consts::TAU / nu as f64)
        / std::f64::consts::PI;
    let n = 20_000u64;
    let values: Vec<f64> = (0..n)
        .map(|k| seen(&shader, &tracer, 0.0, 0.0, k).x as f64)
        .collect();
    let mean = values.iter().sum::<f64>() / n as f64;
    let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    assert!(
        (mean - expected).abs() < 0.02 * expected,
        "mean {mean}, quadrature {expected}"
    );
    // cosine sampling alone (the estimator L(d) for d drawn by the cosine about +y, on a
    // stratified grid) has a spread several times larger: the bright texel is rarely hit
    let m = 200;
    let cosine: Vec<f64> = (0..m * m)
        .map(|k| {
            let (u1, u2) = (
                ((k / m) as f64 + 0.5) / m as f64,
                ((k % m) as f64 + 0.5) / m as f64,
            );
            let (r, phi) = (u1.sqrt(), std::f64::consts::TAU * u2);
            let d = DVec3::new(r * phi.cos(), (1.0 - u1).sqrt(), r * phi.sin());
            env.radiance(d).x as f64
        })
        .collect();
    let cmean = cosine.iter().sum::<f64>() / cosine.len() as f64;
    let csd =
        (cosine.iter().map(|v| (v - cmean).powi(2)).sum::<f64>() / cosine.len() as f64).sqrt();
    assert!(
        (cmean - expected).abs() < 0.05 * expected,
        "cosine mean {cmean}"
    );
    // measured: mean 2.49, sd 4.11; the cosine alone: mean 2.47, sd 20.4
    eprintln!("map + cosine: mean {mean}, sd {sd}; cosine alone: mean {cmean}, sd {csd}");
    assert!(
        sd < 0.25 * csd,
        "sd {sd} against the cosine's {csd}, mean {mean}"
    );
}

#[test]
fn the_environment_is_occluded_inside_a_closed_box() {
    let mut b = common::Builder::default();
    b.cuboid(Vec3::splat(-2.0), Vec3::splat(2.0));
    let scene = b.plain();
    let tracer = Tracer::new(&scene);
    let env = constant_environment(1.0);
    let shader = Shader {
        environment: Some(&env),
        ..Shader::new(&scene, &tracer, dark())
    };
    for key in 0..20 {
        let dir = DVec3::new(0.3, -1.0, 0.2).normalize();
        let hit = tracer.closest_hit(DVec3::ZERO, dir, 0.0, f64::INFINITY);
        assert!(hit.is_some());
        assert_eq!(
            shader.radiance(DVec3::ZERO, dir, hit, key, None),
            Vec3::ZERO
        );
    }
}

/// `(1 / pi) int pi BRDF(v, l) cos dl` over the hemisphere by the midpoint rule in
/// (cos theta, phi): the light a constant white sky of radiance 1 reflects towards `v`.
fn directional_albedo(s: &Surface, v: Vec3) -> f64 {
    let (nt, np) = (800, 400);
    let mut sum = 0.0;
    for i in 0..nt {
        let cos = (i as f64 + 0.5) / nt as f64;
        let sin = (1.0 - cos * cos).sqrt();
        for j in 0..np {
            let phi = std::f64::consts::TAU * (j as f64 + 0.5) / np as f64;
            let l = Vec3::new(
                (sin * phi.cos()) as f32,
                cos as f32,
                (sin * phi.sin()) as f32,
            );
            sum += s.reflect(Vec3::Y, v, l).x as f64 * cos;
        }
    }
    sum / std::f64::consts::PI * (std::f64::consts::TAU / np as f64) / nt as f64
}

#[test]
fn importance_sampled_environment_light_matches_quadrature_of_the_brdf() {
    // a constant sky of radiance 1 over a floor seen 40 degrees off its normal: the mean of the
    // shader's one-sample estimates is the directional albedo (up to the diffuse lobe's
    // 1 - F(n . v) weight, exact for a metal whose base is 1)
    let view = DVec3::new(40f64.to_radians().sin(), -40f64.to_radians().cos(), 0.0);
    for (metallic, roughness, base) in [(1.0, 0.3, 1.0), (1.0, 0.7, 0.8), (0.0, 0.5, 0.6)] {
        let material = Material {
            base_color_factor: Vec4::new(base, base, base, 1.0),
            metallic_factor: metallic,
            roughness_factor: roughness,
            ..Material::default()
        };
        let scene = floor(material, vec![]);
        let tracer = Tracer::new(&scene);
        let env = constant_environment(1.0);
        let shader = Shader {
            environment: Some(&env),
            ..Shader::new(
                &scene,
                &tracer,
                Lighting {
                    materials: MaterialModel::Pbr,
                    ..dark()
                },
            )
        };
        let origin = DVec3::new(0.0, 0.0, 0.0) - view * 1.5;
        let hit = tracer.closest_hit(origin, view, 0.0, f64::INFINITY);
        let n = 40_000;
        let mean = (0..n)
            .map(|k| shader.radiance(origin, view, hit, k, None).x as f64)
            .sum::<f64>()
            / n as f64;
        let s = Surface {
            base: Vec3::splat(base),
            metallic,
            roughness,
        };
        let v = (-view).as_vec3();
        let expected = directional_albedo(&s, v);
        let tolerance = if metallic == 1.0 && base == 1.0 {
            0.01
        } else {
            0.04
        };
        assert!(
            (mean - expected).abs() < tolerance * expected,
            "metallic {metallic} roughness {roughness}: sampled {mean}, quadrature {expected}"
        );
    }
}

#[test]
fn a_sun_disc_half_hidden_by_an_edge_gives_the_penumbra_of_its_covered_area() {
    // a roof at y = 1 over x < 0, the sun straight up with a 10 degree disc (radius tan 5 deg
    // = 0.0875 m on the roof); a floor point at x sees the disc covered beyond offset -x
    let mut b = common::Builder::default();
    b.quad(
        Vec3::new(-20.0, 0.0, 20.0),
        Vec3::new(40.0, 0.0, 0.0),
        Vec3::new(0.0, 0.0, -40.0),
    );
    b.quad(
        Vec3::new(-20.0, 1.0, 20.0),
        Vec3::new(20.0, 0.0, 0.0),
        Vec3::new(0.0, 0.0, -40.0),
    );
    let scene = b.plain();
    let tracer = Tracer::new(&scene);
    let lighting = Lighting {
        sun: 1.0,
        sun_direction: [0.0, 1.0, 0.0],
        sun_angle_deg: 10.0,
        ..dark()
    };
    let shader = Shader::new(&scene, &tracer, lighting.clone());
    let r = 5f64.to_radians().tan();
    // looking down from just below the roof
    let at = |x: f64| -> f64 {
        let origin = DVec3::new(x, 0.5, 0.0);
        let hit = tracer.closest_hit(origin, DVec3::NEG_Y, 0.0, f64::INFINITY);
        let n = 4000;
        (0..n)
            .map(|k| shader.radiance(origin, DVec3::NEG_Y, hit, k, None).x as f64)
            .sum::<f64>()
            / n as f64
    };
    for x in [-0.05f64, 0.0, 0.03, 0.06] {
        // the visible share of the disc: the segment beyond the edge line at offset -x
        let d = x.abs().min(r);
        let segment =
            (r * r * (d / r).acos() - d * (r * r - d * d).sqrt()) / (std::f64::consts::PI * r * r);
        let visible = if x >= 0.0 { 1.0 - segment } else { segment };
        let got = at(x);
        assert!((got - visible).abs() < 0.03, "x {x}: {got} vs {visible}");
    }
    // fully lit (the disc's directions are within 5 degrees of the normal: cos >= 0.996) and dark
    assert!(at(0.2) > 0.996 && at(-0.2) < 1e-3);
    // a point sun casts the hard shadow
    let hard = Shader::new(
        &scene,
        &tracer,
        Lighting {
            sun_angle_deg: 0.0,
            ..lighting
        },
    );
    let origin = DVec3::new(0.03, 0.5, 0.0);
    let hit = tracer.closest_hit(origin, DVec3::NEG_Y, 0.0, f64::INFINITY);
    assert_eq!(hard.radiance(origin, DVec3::NEG_Y, hit, 0, None), Vec3::ONE);
}

#[test]
fn environment_maps_that_cannot_light_a_scene_are_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let square = dir.path().join("square.exr");
    chi_dataset::write_exr_vectors(&square, &[0.5; 48], &["R", "G", "B"], 4, 4).unwrap();
    let err = EnvironmentSource::new(&square, 1.0)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("square.exr") && err.contains("equirectangular"),
        "{err}"
    );
    let negative = dir.path().join("negative.exr");
    let mut values = vec![0.5f32; 24];
    values[7] = -1.0;
    chi_dataset::write_exr_vectors(&negative, &values, &["R", "G", "B"], 4, 2).unwrap();
    let err = EnvironmentSource::new(&negative, 1.0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("negative.exr") && err.contains("-1"), "{err}");
    let err = EnvironmentSource::new(&dir.path().join("absent.exr"), 1.0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("absent.exr"), "{err}");
    // a good one is described by its content hash
    let good = dir.path().join("good.exr");
    chi_dataset::write_exr_vectors(&good, &[0.5; 24], &["R", "G", "B"], 4, 2).unwrap();
    let source = EnvironmentSource::new(&good, 2.0).unwrap();
    assert_eq!(source.sha256.len(), 64);
    assert_eq!(source.load().unwrap().radiance(DVec3::Y), Vec3::splat(1.0));
    // a map changed after it was described is refused, not rendered with
    chi_dataset::write_exr_vectors(&good, &[0.6; 24], &["R", "G", "B"], 4, 2).unwrap();
    let err = source.load().unwrap_err().to_string();
    assert!(err.contains("good.exr") && err.contains("changed"), "{err}");
}

#[test]
fn the_default_lighting_serialises_as_it_always_has() {
    // datasets rendered before materials and environments resume: no new keys by default
    let value = serde_json::to_value(Lighting::default()).unwrap();
    let mut keys: Vec<&String> = value.as_object().unwrap().keys().collect();
    keys.sort();
    assert_eq!(
        keys,
        [
            "ambient",
            "punctual_scale",
            "sky_color",
            "sun",
            "sun_direction"
        ]
    );
}

#[test]
fn rays_pass_through_the_cut_out_half_of_an_alpha_masked_quad() {
    // a 2 m quad at z = -2 facing the camera, alpha 0 on its left texel and 1 on its right
    // (bilinear, clamped): alpha = clamp(2 (u - 0.25), 0, 1) >= 0.5 where u >= 0.5, x >= 0;
    // a wall at z = -5 behind it
    let mut b = common::Builder::default();
    b.quad(
        Vec3::new(-1.0, -1.0, -2.0),
        Vec3::new(2.0, 0.0, 0.0),
        Vec3::new(0.0, 2.0, 0.0),
    );
    b.quad(
        Vec3::new(-20.0, -20.0, -5.0),
        Vec3::new(40.0, 0.0, 0.0),
        Vec3::new(0.0, 40.0, 0.0),
    );
    let plain = b.plain();
    let mut triangles = plain.triangles;
    for t in &mut triangles[2..] {
        t.material = 1;
    }
    let mask = Texture::new(2, 1, vec![Vec4::new(1.0, 1.0, 1.0, 0.0), Vec4::ONE]);
    let masked = Material {
        base_color_texture: Some(TextureRef {
            texture: 0,
            tex_coord: 0,
            wrap_s: WrapMode::ClampToEdge,
            wrap_t: WrapMode::ClampToEdge,
            // the builder's UVs are metres: 2 m of quad is one texture width
            transform: UvTransform::new([0.0, 0.0], 0.0, [0.5, 0.5]),
        }),
        alpha_cutoff: Some(0.5),
        ..Material::default()
    };
    let scene = Scene::from_mesh(
        "masked",
        plain.vertices,
        triangles,
        vec![masked, Material::default()],
        vec![mask],
    );
    let tracer = Tracer::new(&scene);
    let cam = chi_geometry::Camera::pinhole_hfov(64, 64, 90.0).unwrap();
    let pose = chi_geometry::look_at(DVec3::ZERO, DVec3::NEG_Z, DVec3::Y).unwrap();
    let shader = Shader::new(&scene, &tracer, Lighting::default());
    let img = chi_render::render_view(
        &shader,
        &tracer,
        &cam,
        pose,
        chi_render::Sampling { spp: 1, seed: 0 },
        0,
    );
    let (mut through, mut solid) = (0, 0);
    for j in 0..64 {
        for i in 0..64 {
            // where the pixel's ray crosses the quad's plane, by hand
            let d = pose
                .transform_vector3(cam.unproject(glam::DVec2::new(i as f64, j as f64)).unwrap());
            let at = d * (2.0 / -d.z);
            let on_quad = at.x.abs() < 1.0 && at.y.abs() < 1.0;
            if on_quad && at.x.abs() < 1e-3 {
                continue;
            }
            let expected = if on_quad && at.x >= 0.0 { 2.0 } else { 5.0 };
            let z = img.z_depth[j * 64 + i] as f64;
            assert!(
                (z - expected).abs() < 1e-4,
                "pixel ({i}, {j}): z {z}, expected {expected}"
            );
            if on_quad {
                if expected == 2.0 {
                    solid += 1
                } else {
                    through += 1
                }
            }
        }
    }
    assert!(
        through > 300 && solid > 300,
        "{through} through, {solid} solid"
    );
    // shadow rays pass the hole too: from the wall through the cut-out half, not the solid one
    let towards = |x: f64| (DVec3::new(x, 0.0, -2.0) - DVec3::new(x, 0.0, -5.0)).normalize();
    assert!(!tracer.occluded(DVec3::new(-0.5, 0.0, -4.99), towards(-0.5), 0.0, 10.0));
    assert!(tracer.occluded(DVec3::new(0.5, 0.0, -4.99), towards(0.5), 0.0, 10.0));
}

#[test]
fn exposure_reaches_every_pixel_a_sample_reaches_on_the_fisheye_circle() {
    // an empty scene under a linear sky of 0.25: a pixel whose m of 4 samples fall inside the
    // circle has the value 0.25 m / 4, and one stop of exposure doubles it, edge pixels too
    let scene = Scene::from_mesh("empty", vec![], vec![], vec![Material::default()], vec![]);
    let tracer = Tracer::new(&scene);
    let lighting = Lighting {
        sky_color: [0.25; 3],
        ..Lighting::default()
    };
    let cam = chi_geometry::Camera::equidistant_fov(32, 32, 190.0).unwrap();
    let pose = chi_geometry::look_at(DVec3::ZERO, DVec3::NEG_Z, DVec3::Y).unwrap();
    let sampling = chi_render::Sampling { spp: 4, seed: 3 };
    let render = |sensor: chi_render::Sensor| {
        let shader = Shader {
            sensor,
            ..Shader::new(&scene, &tracer, lighting.clone())
        };
        chi_render::render_view(&shader, &tracer, &cam, pose, sampling, 0).rgb
    };
    let plain = render(chi_render::Sensor::default());
    let exposed = render(chi_render::Sensor {
        exposure_ev: 1.0,
        ..Default::default()
    });
    let srgb = |c: f32| chi_render::linear_to_srgb8(c);
    let mut edge = 0;
    for (k, (&p, &e)) in plain.iter().zip(&exposed).enumerate() {
        // the sample count m this pixel's value says
        let m = (0..=4)
            .find(|&m| srgb(0.25 * m as f32 / 4.0) == p)
            .unwrap_or_else(|| panic!("value {p} at {k}"));
        assert_eq!(
            e,
            srgb(0.5 * m as f32 / 4.0),
            "channel {k}: {m} samples inside"
        );
        let (i, j) = ((k / 3) % 32, k / 96);
        let centre = glam::DVec2::new(i as f64, j as f64);
        if (1..4).contains(&m) && cam.unproject(centre).is_none() {
            edge += 1;
        }
    }
    assert!(
        edge > 0,
        "no pixel with its centre outside and a sample inside"
    );
}

"""Renders the same fisheye stereo pair as chi with Blender Cycles (CPU), for the speed
comparison of docs/performance.md ("chi against Blender Cycles"): the scene imported by
Blender's glTF importer, each view's camera placed at the pose chi's dataset.json gives it, an
equidistant fisheye of the same field of view and size, the same samples per pixel, a sun
along chi's sun direction, colour plus the depth and normal passes written as OpenEXR.

Prints one line: "cycles_render_s <seconds for both views, import excluded>".

usage: blender -b --factory-startup -P experiments/render/blender_pair.py -- \
         SCENE.glb DATASET_DIR OUT_DIR THREADS [BOUNCES]
   or, with Blender as a Python module (`pip install bpy==5.0.1`, Python 3.11):
       python experiments/render/blender_pair.py -- SCENE.glb DATASET_DIR OUT_DIR THREADS [BOUNCES]
DATASET_DIR: a chi dataset of that scene (its first frame's view poses, calibration and
render settings are used). BOUNCES: Cycles' max bounces (default 0: direct light only, the
light transport closest to chi's; Blender's default is 12).
"""
import json
import math
import os
import sys
import time

import bpy
import numpy
from mathutils import Matrix, Vector

# Blender 3.4's glTF importer still uses numpy.bool, which numpy 1.24 removed
if not hasattr(numpy, "bool"):
    numpy.bool = bool

args = sys.argv[sys.argv.index("--") + 1:]
scene_path, data_dir, out_dir, threads = args[0], args[1], args[2], int(args[3])
bounces = int(args[4]) if len(args) > 4 else 0
man = json.load(open(os.path.join(data_dir, "dataset.json")))
cal = json.load(open(os.path.join(data_dir, "calibration.json")))
if cal["opencv_model"] != "fisheye" or cal.get("lens", {}).get("model") != "equidistant":
    raise SystemExit("blender_pair.py compares equidistant fisheye datasets")

bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=scene_path)
scene = bpy.context.scene
scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = man["render"]["spp"]
scene.cycles.use_adaptive_sampling = False
scene.cycles.use_denoising = False
scene.cycles.max_bounces = bounces
# keep the synced scene and its BVH between the two views, as chi builds its BVH once
scene.render.use_persistent_data = True
scene.render.threads_mode = "FIXED"
scene.render.threads = threads
w, h = cal["image_size"]
scene.render.resolution_x, scene.render.resolution_y = w, h
scene.render.resolution_percentage = 100
if hasattr(scene.render.image_settings, "media_type"):  # Blender 5: multilayer is a media type
    scene.render.image_settings.media_type = "MULTI_LAYER_IMAGE"
scene.render.image_settings.file_format = "OPEN_EXR_MULTILAYER"
scene.render.image_settings.color_depth = "32"
layer = scene.view_layers[0]
layer.use_pass_z = True
layer.use_pass_normal = True

world = bpy.data.worlds.new("sky")
world.use_nodes = True
world.node_tree.nodes["Background"].inputs[0].default_value = (0.6, 0.7, 0.9, 1.0)
world.node_tree.nodes["Background"].inputs[1].default_value = 0.4
scene.world = world
sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", type="SUN"))
sun.data.energy = 3.0
scene.collection.objects.link(sun)
# chi's sun direction (towards the sun, glTF world, y up) -> Blender's z up; a sun lamp shines
# along its local -z
d = man["render"]["lighting"].get("sun_direction", [0.3, 1.0, 0.2])
towards = (d[0], -d[2], d[1])
sun.rotation_euler = Vector(towards).to_track_quat("Z", "Y").to_euler()

cam_data = bpy.data.cameras.new("fisheye")
cam_data.type = "PANO"
# Blender 3.x keeps the panorama settings in the Cycles namespace, 4.0 and later on the camera
lens = cam_data if hasattr(cam_data, "panorama_type") else cam_data.cycles
lens.panorama_type = "FISHEYE_EQUIDISTANT"
lens.fisheye_fov = math.radians(2 * cal["max_theta_deg"])
camera = bpy.data.objects.new("camera", cam_data)
scene.collection.objects.link(camera)
scene.camera = camera

# glTF world (y up) -> Blender world (z up), and Blender camera axes (y up, looking along -z)
# -> OpenCV camera axes (y down, z forward)
gltf_to_blender = Matrix(((1, 0, 0, 0), (0, 0, -1, 0), (0, 1, 0, 0), (0, 0, 0, 1)))
blender_cam_to_opencv = Matrix(((1, 0, 0, 0), (0, -1, 0, 0), (0, 0, -1, 0), (0, 0, 0, 1)))
frame = man["frames"][0]
os.makedirs(out_dir, exist_ok=True)
total = 0.0
for view, pose in frame["views"].items():
    camera.matrix_world = gltf_to_blender @ Matrix(pose["camera_to_world"]) @ blender_cam_to_opencv
    scene.render.filepath = os.path.join(out_dir, f"{view}.exr")
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    total += time.perf_counter() - start
print(f"cycles_render_s {total:.3f}")

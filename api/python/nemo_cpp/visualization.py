"""nemolib.visualization's names: the pictures the official examples draw, from the same
inputs (torch tensors or numpy arrays).

- get_prediction_image(_full), get_prediction_image_from_decoder_output: the official
  mosaics (input | pointmap as colours | confidence in jet | masks), value for value: the same
  arithmetic in the same dtypes, matplotlib's colormaps (needs matplotlib).
- draw_3d_box, draw_pose_axes: the official drawings with OpenCV's projection and lines, pixel
  for pixel (needs OpenCV).
- get_point_cloud_image, save_point_cloud_html, get_opencv_camera_frustum, visualize_nemo:
  the official plotly scene (points, colours, axis ranges, camera, camera frustums). The HTML
  needs plotly. The image is plotly's own export when plotly and kaleido are installed (the
  official's pixels); without kaleido (Debian packages none) the same scene is drawn by
  matplotlib's 3D axes instead: the same points, colours, view and frustums, not the same
  pixels.
A missing package is an ImportError that names it, raised by the function that needs it.
"""
import io
import math
from collections.abc import Sequence

import numpy as np

from . import _torch
from .utils import confidence_to_imgs

__all__ = ["CAM_COLORS", "OPENGL", "cat", "confidence_to_imgs", "device", "draw_3d_box",
           "draw_pose_axes", "get_opencv_camera_frustum", "get_point_cloud_image",
           "get_prediction_image", "get_prediction_image_from_decoder_output",
           "get_prediction_image_full", "save_point_cloud_html", "to_device", "to_numpy",
           "todevice", "visualize_nemo"]

device = "cpu"  # where the official puts its tensors; the engine runs on the CPU

OPENGL = np.array([[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]])
CAM_COLORS = [(255, 0, 0), (0, 0, 255), (0, 255, 0), (255, 0, 255), (255, 204, 0), (0, 204, 204),
              (128, 255, 255), (255, 128, 255), (255, 255, 128), (0, 0, 0), (128, 128, 128)]


def _need(module, what, package):
    try:
        return __import__(module, fromlist=["_"])
    except ImportError:
        raise ImportError(f"{what} needs {module.split('.')[0]} (Debian: apt-get install {package})") from None


def todevice(batch, device, callback=None, non_blocking=False):
    """Tensors of a dict / list / tuple (nested) moved to `device`, or to numpy arrays for
    device "numpy" (numpy arrays become tensors for any other device)."""
    if callback:
        batch = callback(batch)
    if isinstance(batch, dict):
        return {k: todevice(v, device) for k, v in batch.items()}
    if isinstance(batch, (tuple, list)):
        return type(batch)(todevice(x, device) for x in batch)
    if device == "numpy":
        return _torch.numpy(batch) if _torch.is_tensor(batch) else batch
    if isinstance(batch, np.ndarray):
        batch = _torch.need_torch("todevice").from_numpy(batch)
    if _torch.is_tensor(batch):
        batch = batch.to(device, non_blocking=non_blocking)
    return batch


to_device = todevice


def to_numpy(x):
    return todevice(x, "numpy")


def cat(a, b):
    return np.concatenate((a.reshape(-1, 3), b.reshape(-1, 3)))


# ---- pose drawings (OpenCV) -----------------------------------------------------------------

def _project(points, pose_4x4, intrinsic):
    """Pixels (truncated to int, as the official) of object points under the pose, and the
    points' depths in the camera. The intrinsics as float64: OpenCV refuses integer ones
    (nemo_demo.py's), and converts float32 ones to float64 itself."""
    cv2 = _need("cv2", "drawing a pose", "python3-opencv")
    R, t = pose_4x4[:3, :3], pose_4x4[:3, 3].reshape(3, 1)
    K = np.asarray(_torch.numpy(intrinsic), np.float64)
    pixels, _ = cv2.projectPoints(points, cv2.Rodrigues(R)[0], t, K, None)
    return cv2, pixels.reshape(-1, 2).astype(int), (R @ points.T + t).T[:, 2]


# The cube's corners (x, y, z signs) and its 12 edges: the back face (z < 0), the front face,
# the four sides.
_CUBE = np.float32([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                    [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]])
_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
          (0, 4), (1, 5), (2, 6), (3, 7)]


def draw_3d_box(image, pose_4x4, intrinsic, scale=0.1, hide_back_faces=True, color=None):
    """A cube of side `scale` about the object origin, drawn into `image` (in place, and
    returned): edges far to near, 2 px, shaded by depth (near white, far dark blue) unless
    `color`; with hide_back_faces only edges whose both ends are in front of the camera."""
    pose_4x4 = _torch.numpy(pose_4x4)
    cube = _CUBE * np.float32(scale / 2)
    cv2, pixels, depth = _project(cube, pose_4x4, intrinsic)
    edges = [e for e in _EDGES if not hide_back_faces or (depth[e[0]] > 0 and depth[e[1]] > 0)]
    edges.sort(key=lambda e: (depth[e[0]] + depth[e[1]]) / 2, reverse=True)  # stable: ties keep order
    near, span = np.min(depth), np.max(depth) - np.min(depth) + 1e-6
    for i, j in edges:
        a = 1.0 - ((depth[i] + depth[j]) * 0.5 - near) / span  # 1 nearest, 0 farthest
        c = color if color else (int(255 * a), int(255 * a), int(255 * (0.4 + 0.6 * a)))
        cv2.line(image, tuple(pixels[i]), tuple(pixels[j]), c, 2)
    return image


def draw_pose_axes(image, pose_4x4, intrinsic, axis_length=0.1):
    """The object's x, y, z axes (red, green, blue in BGR order: (0, 0, 255), (0, 255, 0),
    (255, 0, 0)), `axis_length` long, as arrows into `image` (in place, and returned)."""
    axes = np.float32([[0, 0, 0], [axis_length, 0, 0], [0, axis_length, 0], [0, 0, axis_length]])
    cv2, p, _ = _project(axes, _torch.numpy(pose_4x4), intrinsic)
    for end, c in ((1, (0, 0, 255)), (2, (0, 255, 0)), (3, (255, 0, 0))):
        cv2.arrowedLine(image, tuple(p[0]), tuple(p[end]), c, 2)
    return image


# ---- the prediction mosaics ------------------------------------------------------------------

def _rows(x):
    """[..., h, w, c] -> [(... h), w, c] as numpy (the official's "(b t h) w c")."""
    x = to_numpy(x)
    return x.reshape(-1, *x.shape[-2:])


def _images_rows(xyz_images):
    """[b, t, c, h, w] images -> [(b t h), w, c]."""
    x = to_numpy(xyz_images)
    return _rows(np.moveaxis(x, 2, -1))


def _colored(maps, expected_max, colormap="jet"):
    """Maps [n, h, w] -> their colormap images stacked as rows [(n h), w, 3]."""
    return _rows(np.stack(confidence_to_imgs(maps, expected_max, colormap)))


def _to_uint8(columns):
    """Columns side by side, times 255, cast to uint8 (the official's order of operations:
    the cast truncates, and out-of-range values wrap as numpy's cast does)."""
    return (np.concatenate(columns, axis=1) * 255).astype(np.uint8)


def get_prediction_image(xyz_images, est_xyz, est_xyz_conf):
    """images [b, t, 3, h, w] | pts3d [b, t, h, w, 3] as (p + 1) / 2 | conf [b, t, h, w] in
    jet (scaled by the largest): one uint8 image, crops as rows."""
    conf = to_numpy(est_xyz_conf)
    return _to_uint8([_images_rows(xyz_images), (_rows(est_xyz) + 1) / 2,
                      _colored(conf.reshape(-1, *conf.shape[-2:]), "inf")])


def get_prediction_image_full(xyz_images, est_xyz, est_xyz_conf, est_depth_scaled,
                              est_depth_scaled_conf, est_mask, est_mask_full, show_depth=False):
    """The official mosaic per batch row: images [b, t, 3, h, w] | pts3d [(b t), h, w, 3] as
    (p + 1) / 2 | conf in jet | (show_depth: depth_scaled in plasma, depth_scaled_conf in
    jet) | mask > 0.5 | mask_full > 0.5; a list of b uint8 images [t h, W, 3]."""
    columns = [_images_rows(xyz_images), (_rows(est_xyz) + 1) / 2, _colored(to_numpy(est_xyz_conf), "inf")]
    if show_depth:
        columns += [_colored(to_numpy(est_depth_scaled), 1, "plasma"),
                    _colored(to_numpy(est_depth_scaled_conf), "inf")]
    columns += [_colored(to_numpy(m) > 0.5, 1) for m in (est_mask, est_mask_full)]
    return np.split(_to_uint8(columns), to_numpy(xyz_images).shape[0])


def get_prediction_image_from_decoder_output(xyz_images, decoder_output, show_depth=False):
    """get_prediction_image_full of decode_images' dict (its maps [b, t, ...])."""
    flat = {k: to_numpy(v) for k, v in decoder_output.items()}
    flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in flat.items()}
    return get_prediction_image_full(xyz_images, flat["pts3d"], flat["conf"], flat["depth_scaled"],
                                     flat["depth_scaled_conf"], flat["mask"], flat["mask_full"],
                                     show_depth)


# ---- point clouds: the plotly scene ----------------------------------------------------------

def _rgb_text(color):
    """A colour as plotly takes it: (r, g, b) in [0, 1] -> "rgb(R, G, B)"; a name as it is."""
    if isinstance(color, str):
        return color  # the official's Sequence test sends a name through int("b" * 255)
    return f"rgb({int(color[0] * 255)}, {int(color[1] * 255)}, {int(color[2] * 255)})"


def _frustum(R, t, scale):
    """A camera's centre [3] and image-plane corners [3, 4] (top-right, top-left,
    bottom-left, bottom-right at depth 2 * scale, OpenCV axes) in the world: R, t the
    camera-to-world rotation and position."""
    corners = np.array([[1, -1, 2], [-1, -1, 2], [-1, 1, 2], [1, 1, 2]]).T * scale
    R, t = np.asarray(to_numpy(R), np.float64), np.asarray(to_numpy(t), np.float64).reshape(3, 1)
    return t[:, 0], R @ corners + t


def _corner_colors(image):
    """The colours of an image's corners in the frustum's corner order, in [0, 1]."""
    image = to_numpy(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"Image must be HxWx3 RGB array, got shape {image.shape}")
    if image.max() > 1:
        image = image / 255.0
    return [image[0, -1], image[0, 0], image[-1, 0], image[-1, -1]]


def get_opencv_camera_frustum(R, t, scale=0.1, size=2, color="blue", image=None):
    """A camera (R: camera-to-world rotation, t: its position) as plotly traces: four rays
    from the centre to the image-plane corners, the plane's edges, the centre as a dot, and
    with `image` the plane filled with two of its corner colours. Needs plotly."""
    go = _need("plotly.graph_objects", "get_opencv_camera_frustum", "python3-plotly")
    color = _rgb_text(color)
    centre, corners = _frustum(R, t, scale)

    def line(a, b):
        return go.Scatter3d(x=[a[0], b[0]], y=[a[1], b[1]], z=[a[2], b[2]], mode="lines",
                            line=dict(color=color, width=size), showlegend=False)

    traces = [line(centre, corners[:, i]) for i in range(4)]
    traces += [line(corners[:, i], corners[:, (i + 1) % 4]) for i in range(4)]
    traces.append(go.Scatter3d(x=[centre[0]], y=[centre[1]], z=[centre[2]], mode="markers",
                               marker=dict(size=size, color=color), showlegend=False))
    if image is not None:
        faces = _corner_colors(image)[:2]
        traces.append(go.Mesh3d(x=corners[0], y=corners[1], z=corners[2], i=[0, 0], j=[1, 2], k=[2, 3],
                                facecolor=[_rgb_text(c) for c in faces], showscale=False, opacity=1.0))
    return traces


class _Scene:
    """What the official point-cloud figure shows: points [n, 3], colours [n, 3] in [0, 1]
    (default (p + 1) / 2 clipped), the axis half-range, and camera frustums."""

    def __init__(self, pointcloud, color, downsample, axis_size, camera_poses, camera_images,
                 frustum_scale, camera_colors):
        points = to_numpy(pointcloud).reshape((-1, 3))
        color = to_numpy(color).reshape((-1, 3)) if color is not None else np.clip((points + 1) / 2, 0, 1)
        if downsample:  # with replacement, from torch's global generator as the official
            if _torch.torch is not None:
                ids = _torch.torch.randint(0, points.shape[0], (downsample,)).numpy()
            else:
                ids = np.random.randint(0, points.shape[0], downsample)
            points, color = points[ids], color[ids]
        self.points, self.colors = points, color
        self.axis_size = np.max(np.linalg.norm(points, axis=1)) if axis_size is None else axis_size
        self.cameras = []  # (R, t, colour, image)
        if camera_poses is not None:
            many = isinstance(camera_colors, Sequence) and not isinstance(camera_colors, str)
            for i, pose in enumerate(to_numpy(camera_poses)):
                image = camera_images[i] if camera_images else None
                self.cameras.append((pose[:3, :3], pose[:3, 3], camera_colors[i] if many else camera_colors,
                                     image))
        self.frustum_scale = frustum_scale


def _size(width, height):
    if width is None and height is None:
        return 800, 600
    if height is None:
        return width, width * 3 / 4
    if width is None:
        return height * 4 / 3, height
    return width, height


def _camera(camera_up, camera_center, camera_eye):
    return dict(up=camera_up or dict(x=0, y=0, z=1), center=camera_center or dict(x=0, y=0, z=0),
                eye=camera_eye or dict(x=2.0, y=2.0, z=2.0))


def _plotly_figure(scene, marker_size, camera, aspectmode, figure=None):
    go = _need("plotly.graph_objects", "a point-cloud figure", "python3-plotly")
    if figure is None:
        figure = go.Figure()
        r = [-scene.axis_size, scene.axis_size]
        axis = dict(visible=True, range=r, tickvals=[], ticktext=[])
        figure.update_layout(scene=dict(xaxis=dict(axis, title="X"), yaxis=dict(axis, title="Y"),
                                        zaxis=dict(axis, title="Z"), aspectmode=aspectmode,
                                        dragmode="orbit"),
                             scene_camera=camera)
    figure.data = []
    p = scene.points
    figure.add_trace(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="markers", showlegend=False,
                                  marker=dict(size=marker_size, color=scene.colors, opacity=1.0)))
    for R, t, color, image in scene.cameras:
        for trace in get_opencv_camera_frustum(R, t, scale=scene.frustum_scale, size=5, color=color,
                                               image=image):
            figure.add_trace(trace)
    return figure


def _matplotlib_image(scene, marker_size, camera, width, height):
    """The scene drawn by matplotlib's 3D axes, [height, width, 3] uint8: plotly's view
    (eye about centre, up) as elevation, azimuth, roll about the vertical axis nearest to
    up, the eye's distance as zoom against plotly's default eye (1.25, 1.25, 1.25), never
    closer than the whole box; plotly's marker diameters and line widths in pixels as points
    (100 dpi)."""
    figure_mod = _need("matplotlib.figure", "get_point_cloud_image without kaleido", "python3-matplotlib")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    w, h = int(round(width)), int(round(height))
    dpi, pt = 100, 72 / 100  # points per pixel
    fig = figure_mod.Figure(figsize=((w + 1e-3) / dpi, (h + 1e-3) / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes([0, 0, 1, 1], projection="3d")
    d = np.array([camera["eye"][k] - camera["center"][k] for k in "xyz"], np.float64)
    up = np.array([camera["up"][k] for k in "xyz"], np.float64)
    v = int(np.argmax(np.abs(up)))
    a0, a1 = (v + 1) % 3, (v + 2) % 3
    n = np.linalg.norm(d) or 1.0
    ax.view_init(elev=math.degrees(math.asin(d[v] / n)), azim=math.degrees(math.atan2(d[a1], d[a0])),
                 roll=180 if up[v] < 0 else 0, vertical_axis="xyz"[v])
    r = scene.axis_size
    ax.set_xlim(-r, r), ax.set_ylim(-r, r), ax.set_zlim(-r, r)
    ax.set_box_aspect((1, 1, 1), zoom=min(1.25 * math.sqrt(3) / n, 1.0))  # closer: never past the box
    ax.set_xlabel("X"), ax.set_ylabel("Y"), ax.set_zlabel("Z")
    ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
    p = scene.points
    ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=np.clip(scene.colors, 0, 1), s=(marker_size * pt) ** 2,
               depthshade=False, linewidths=0)
    for R, t, color, image in scene.cameras:
        c = color if isinstance(color, str) else tuple(float(x) for x in color[:3])
        centre, corners = _frustum(R, t, scene.frustum_scale)
        for i in range(4):
            for a, b in ((centre, corners[:, i]), (corners[:, i], corners[:, (i + 1) % 4])):
                ax.plot(*zip(a, b), color=c, linewidth=5 * pt)
        ax.scatter(*centre, color=c, s=(5 * pt) ** 2, depthshade=False)
        if image is not None:
            faces = [[corners[:, 0], corners[:, 1], corners[:, 2]], [corners[:, 0], corners[:, 2], corners[:, 3]]]
            ax.add_collection3d(Poly3DCollection(faces, facecolors=_corner_colors(image)[:2]))
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:h, :w, :3].copy()


def get_point_cloud_image(pointcloud, color=None, width=None, height=None, marker_size=1,
                          figure=None, camera_poses=None, axis_size=None, camera_up=None,
                          camera_center=None, camera_eye=None, aspectmode="cube", downsample=None,
                          camera_images=None, frustum_scale=0.1, camera_colors="black"):
    """A point cloud [..., 3] (colours [..., 3] in [0, 1], default (p + 1) / 2) as an RGB
    image [height, width, 3] (800 x 600 by default; one side given: 4:3) and the plotly
    figure (None without plotly): axes +-axis_size (default the farthest point), plotly's
    camera (eye, centre, up), camera_poses [n, 4, 4] camera-to-world as frustums, downsample
    points drawn with replacement. Pixels: plotly's export with kaleido, matplotlib's drawing
    of the scene without (module docstring)."""
    width, height = _size(width, height)
    scene = _Scene(pointcloud, color, downsample, axis_size, camera_poses, camera_images,
                   frustum_scale, camera_colors)
    camera = _camera(camera_up, camera_center, camera_eye)
    try:
        fig = _plotly_figure(scene, marker_size, camera, aspectmode, figure)
    except ImportError:
        fig = None
    try:
        import kaleido  # noqa: F401  (plotly's image export)
    except ImportError:
        return _matplotlib_image(scene, marker_size, camera, width, height), fig
    from PIL import Image

    png = fig.to_image(format="png", width=width, height=height)
    return np.array(Image.open(io.BytesIO(png)).convert("RGB")), fig


def save_point_cloud_html(pointcloud, color=None, width=None, height=None, marker_size=1,
                          camera_poses=None, axis_size=None, camera_up=None, camera_center=None,
                          camera_eye=None, aspectmode="cube", downsample=None, camera_images=None,
                          frustum_scale=0.1, camera_colors="black", html_file="pointcloud.html"):
    """get_point_cloud_image's plotly figure as an interactive HTML page (plotly.js from its
    CDN), `html_file`. Needs plotly. (width and height: the official takes them and does not
    use them.)"""
    scene = _Scene(pointcloud, color, downsample, axis_size, camera_poses, camera_images,
                   frustum_scale, camera_colors)
    figure = _plotly_figure(scene, marker_size, _camera(camera_up, camera_center, camera_eye), aspectmode)
    figure.write_html(html_file, include_plotlyjs="cdn")


def visualize_nemo(images, encoder_results, decoder_results=None, camera_poses=None, conf=0.1,
                   feature_decomposition=None):
    """NeMO surface points | the prediction mosaic | the confident pointmap pixels in their
    image colours (with camera_poses as frustums), side by side; feature_decomposition
    "pca": the NeMO points coloured by a 3-component PCA of features_3d (needs
    scikit-learn)."""
    colors = None
    if feature_decomposition == "pca":
        decomposition = _need("sklearn.decomposition", "feature_decomposition='pca'", "python3-sklearn")
        preprocessing = _need("sklearn.preprocessing", "feature_decomposition='pca'", "python3-sklearn")
        features = to_numpy(encoder_results["features_3d"])[0]
        colors = preprocessing.minmax_scale(decomposition.PCA(n_components=3).fit_transform(features))
    if decoder_results is None:
        return get_point_cloud_image(to_numpy(encoder_results["surface_points"]), color=colors,
                                     axis_size=0.5, marker_size=3)[0]
    prediction = get_prediction_image_from_decoder_output(images, decoder_results)[0]
    height = prediction.shape[0]
    nemo_image = get_point_cloud_image(to_numpy(encoder_results["surface_points"]), height=height,
                                       color=colors, axis_size=0.5, marker_size=3)[0]
    confident = to_numpy(decoder_results["conf"])[0] > conf
    pixels = np.moveaxis(to_numpy(images)[0], 1, -1)  # [t, h, w, 3]
    xyz_image = get_point_cloud_image(to_numpy(decoder_results["pts3d"])[0][confident][None],
                                      height=height, color=pixels[confident][None], axis_size=0.5,
                                      marker_size=3, camera_poses=camera_poses, downsample=10_000,
                                      frustum_scale=0.05)[0]
    return np.concatenate([nemo_image, prediction, xyz_image], axis=1)

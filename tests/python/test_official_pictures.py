"""nemo_cpp.utils' official helpers and nemo_cpp.visualization's pictures, each against a
reference computed here another way (the formula, matplotlib's colour table indexed by
hand, a projection in numpy)."""
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch")
cv2 = pytest.importorskip("cv2")
matplotlib = pytest.importorskip("matplotlib")


@pytest.fixture(scope="module")
def U(nemo_cpp):
    from nemo_cpp import utils

    return utils


@pytest.fixture(scope="module")
def V(nemo_cpp):
    from nemo_cpp import visualization

    return visualization


def test_box_rotation_transform(U):
    rng = np.random.default_rng(1)
    pts = torch.from_numpy(rng.normal(size=(37, 3)).astype(np.float32))
    box = U.get_3d_bbox(pts)
    np.testing.assert_array_equal(box.numpy(), np.r_[pts.numpy().min(0), pts.numpy().max(0)])
    np.testing.assert_array_equal(U.get_3d_bbox(pts.numpy()), box.numpy())
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        U.get_3d_bbox(pts[:, :2])

    axis = torch.from_numpy(rng.normal(size=(5, 3)))
    theta = torch.from_numpy(rng.uniform(-3, 3, 5))
    R = U.rodrigues_rotation(axis, theta)
    v = rng.normal(size=3)
    for i in range(5):  # v rotated about the unit axis k: v cos + (k x v) sin + k (k.v)(1 - cos)
        k = axis[i].numpy() / np.linalg.norm(axis[i].numpy())
        c, s = np.cos(theta[i].item()), np.sin(theta[i].item())
        want = v * c + np.cross(k, v) * s + k * (k @ v) * (1 - c)
        np.testing.assert_allclose(R[i].numpy() @ v, want, atol=1e-12)
    assert isinstance(U.rodrigues_rotation(axis.numpy(), theta.numpy()), np.ndarray)

    T = torch.eye(4, dtype=torch.float64).repeat(5, 1, 1)
    T[:, :3, :3], T[:, :3, 3] = R, torch.from_numpy(rng.normal(size=(5, 3)))
    p = torch.from_numpy(rng.normal(size=(5, 11, 3)))
    scale = torch.from_numpy(rng.uniform(0.5, 2, 5))
    got = U.batch_transform_points(p, T, scale)
    want = scale.numpy()[:, None, None] * (np.einsum("bij,bnj->bni", R.numpy(), p.numpy()) + T[:, None, :3, 3].numpy())
    np.testing.assert_allclose(got.numpy(), want, atol=1e-12)
    assert torch.equal(U.batch_transform_points(p), p)
    with pytest.raises(ValueError, match=r"\[5, 4, 4\]"):
        U.batch_transform_points(p, T[:2])


def test_masks_to_bounding_boxes(U):
    masks = torch.zeros(2, 1, 20, 30)
    masks[0, 0, 2:6, 3:9] = 1  # 24 pixels
    masks[0, 0, 6, 9] = 1  # touches the first at a corner: one 8-connected component
    masks[0, 0, 15:17, 20:22] = 1  # 4 pixels: below minimum_area
    masks[1, 0, 10:19, 1:4] = 1
    conf = torch.rand(2, 1, 20, 30)
    boxes, confs, parts = U.masks_to_bounding_boxes(masks, conf, minimum_area=5)
    assert [[tuple(int(v) for v in b) for b in row] for row in boxes] == [[(3, 2, 10, 7)], [(1, 10, 4, 19)]]
    first = masks[0, 0].clone()
    first[15:17, 20:22] = 0
    assert torch.equal(parts[0][0], first)
    assert confs[0][0] == pytest.approx(conf[0, 0][first > 0].mean().item(), rel=1e-6)
    assert confs[1][0] == pytest.approx(conf[1, 0, 10:19, 1:4].mean().item(), rel=1e-6)
    assert len(U.masks_to_bounding_boxes(masks, conf)[0][0]) == 2


def test_scale_images_and_tensors(U):
    maps = torch.arange(2 * 3 * 2 * 2, dtype=torch.float32).reshape(2, 3, 2, 2)
    up = U.scale_images(maps, 4, 6, mode="nearest", align_corners=None)
    assert tuple(up.shape) == (2, 3, 4, 6)
    np.testing.assert_array_equal(up.numpy(), maps.numpy().repeat(2, axis=2).repeat(3, axis=3))
    np.testing.assert_array_equal(U.scale_images(maps.numpy(), 2, 2), maps.numpy())  # bilinear, same size

    pixels = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    t = U.MaybeToTensor()(pixels)
    assert isinstance(t, torch.Tensor) and t.dtype == torch.float32 and tuple(t.shape) == (3, 4, 5)
    np.testing.assert_array_equal(t.numpy(), np.transpose(pixels, (2, 0, 1)).astype(np.float32) / np.float32(255))
    assert U.MaybeToTensor()(t) is t
    from PIL import Image

    np.testing.assert_array_equal(U.MaybeToTensor()(Image.fromarray(pixels)).numpy(), t.numpy())
    assert tuple(U.MaybeToTensor()(np.zeros((4, 5), np.float64)).shape) == (1, 4, 5)
    assert isinstance(U.to_numpy(t), np.ndarray) and U.to_numpy(pixels) is pixels


def jet(x, name="jet"):
    """matplotlib's colour table, indexed as Colormap.__call__ indexes it: floor(x N),
    x = 1 the last entry."""
    cmap = matplotlib.colormaps[name]
    cmap._init()
    idx = np.minimum(np.floor(np.asarray(x) * cmap.N).astype(int), cmap.N - 1)
    return cmap._lut[idx, :3]


def test_confidence_to_imgs(U):
    conf = torch.rand(3, 4, 5) * 2
    imgs = U.confidence_to_imgs(conf.numpy(), "inf")
    top = conf.numpy().max() + 1e-5
    assert len(imgs) == 3
    for i in range(3):
        np.testing.assert_array_equal(imgs[i], jet(conf.numpy()[i] / top))
    plasma = U.confidence_to_imgs(conf.numpy() / 2, 1, colormap="plasma")
    np.testing.assert_array_equal(plasma[2], jet(conf.numpy()[2] / 2, "plasma"))


def decoder_output(b, t, S, seed):
    g = torch.Generator().manual_seed(seed)
    return {"pts3d": torch.rand(b, t, S, S, 3, generator=g) * 2.4 - 1.2,  # some outside [-1, 1]
            "conf": 1 + torch.rand(b, t, S, S, generator=g), "depth_scaled": torch.rand(b, t, S, S, generator=g),
            "depth_scaled_conf": torch.rand(b, t, S, S, generator=g) * 3,
            "mask": torch.rand(b, t, S, S, generator=g), "mask_full": torch.rand(b, t, S, S, generator=g)}


def test_prediction_images(V):
    """The decoder mosaic: per crop, input | (pts3d + 1) / 2 | conf in jet | masks > 0.5,
    times 255 and cast to uint8 (values outside [0, 1] wrap as numpy's cast does)."""
    b, t, S = 2, 3, 8
    images = torch.rand(b, t, 3, S, S)
    out = decoder_output(b, t, S, 5)
    got = V.get_prediction_image_from_decoder_output(images, out)
    conf = out["conf"].numpy()
    top = conf.max() + 1e-5
    assert len(got) == b
    for i in range(b):
        rows = []
        for j in range(t):
            columns = [np.transpose(images[i, j].numpy(), (1, 2, 0)), (out["pts3d"][i, j].numpy() + 1) / 2,
                       jet(conf[i, j] / top)]
            columns += [jet((out[k][i, j].numpy() > 0.5).astype(np.float64)) for k in ("mask", "mask_full")]
            rows.append(np.concatenate([c.astype(np.float64) for c in columns], axis=1))
        want = (np.concatenate(rows) * 255).astype(np.uint8)
        assert got[i].dtype == np.uint8 and got[i].shape == (t * S, 5 * S, 3)
        np.testing.assert_array_equal(got[i], want)
    depth = V.get_prediction_image_from_decoder_output(images, out, show_depth=True)[1]
    assert depth.shape == (t * S, 7 * S, 3)
    np.testing.assert_array_equal(depth[:S, 3 * S:4 * S], (jet(out["depth_scaled"][1, 0].numpy(), "plasma") * 255).astype(np.uint8))
    short = V.get_prediction_image(images, out["pts3d"], out["conf"])
    assert short.shape == (b * t * S, 3 * S, 3)
    np.testing.assert_array_equal(short[:t * S, :3 * S], got[0][:, :3 * S])


def projected(points, T, K):
    cam = points @ T[:3, :3].T + T[:3, 3]
    uv = cam[:, :2] / cam[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    return uv.astype(int), cam[:, 2]


def pose(angle, t):
    c, s = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    T[:3, 3] = t
    return T


def test_draw_3d_box_and_axes(V):
    K = np.array([[1000, 0, 112], [0, 1000, 112], [0, 0, 1]], np.float32)
    T = pose(0.5, [0.01, -0.02, 1.5])
    corners = np.array([[x, y, z] for z in (-1, 1) for x, y in ((-1, -1), (1, -1), (1, 1), (-1, 1))]) * 0.05
    uv, depth = projected(corners, T, K)
    edges = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
    want = np.zeros((224, 224, 3), np.uint8)
    for i, j in edges:
        cv2.line(want, tuple(map(int, uv[i])), tuple(map(int, uv[j])), (10, 200, 30), 2)
    img = np.zeros((224, 224, 3), np.uint8)
    assert V.draw_3d_box(img, T, K, scale=0.1, color=(10, 200, 30)) is img
    np.testing.assert_array_equal(img, want)

    # Depth shading: the nearest edge is drawn last, 255 a, 255 a, 255 (0.4 + 0.6 a).
    shaded = V.draw_3d_box(np.zeros((224, 224, 3), np.uint8), torch.from_numpy(T), K, scale=0.1)
    mean = {e: (depth[e[0]] + depth[e[1]]) / 2 for e in edges}
    near = min(mean, key=mean.get)
    a = 1 - (mean[near] - depth.min()) / (depth.max() - depth.min() + 1e-6)
    mid = (uv[near[0]] + uv[near[1]]) // 2
    assert tuple(shaded[mid[1], mid[0]]) == (int(255 * a), int(255 * a), int(255 * (0.4 + 0.6 * a)))
    integer = V.draw_3d_box(np.zeros((224, 224, 3), np.uint8), T, K.astype(np.int64), scale=0.1)
    np.testing.assert_array_equal(integer, shaded)  # nemo_demo.py's camera: OpenCV refuses int64
    behind = pose(0.5, [0, 0, -1])  # every corner behind the camera: nothing drawn
    assert not V.draw_3d_box(np.zeros((224, 224, 3), np.uint8), behind, K).any()

    axes = V.draw_pose_axes(np.zeros((224, 224, 3), np.uint8), T, K, axis_length=0.05)
    ends, _ = projected(np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.05]]), T, K)
    for k, bgr in ((1, (0, 0, 255)), (2, (0, 255, 0)), (3, (255, 0, 0))):
        u, v = (ends[0] + 0.8 * (ends[k] - ends[0])).astype(int)
        patch = axes[v - 1:v + 2, u - 1:u + 2].reshape(-1, 3)
        assert any(tuple(p) == bgr for p in patch), k


def test_point_cloud_pictures(V, tmp_path):
    """The point-cloud figure: plotly's scene (points, axis range, camera, frustums); the
    image: its own export with kaleido, else matplotlib's drawing of that scene."""
    go = pytest.importorskip("plotly.graph_objects")
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.3, 0.3, (1, 400, 3)).astype(np.float32)
    red = np.tile([[1.0, 0.0, 0.0]], (400, 1))
    poses = torch.from_numpy(np.stack([np.linalg.inv(pose(a, [0, 0, 1.2])) for a in (0.0, 0.6)]))
    image, fig = V.get_point_cloud_image(pts, color=red, height=120, axis_size=0.5, marker_size=3,
                                         camera_poses=poses, camera_colors=[(0, 0, 1), (0, 1, 0)],
                                         camera_up=dict(x=0, y=-1, z=0), camera_eye=dict(x=0.8, y=-0.8, z=-0.8))
    assert image.shape == (120, 160, 3) and image.dtype == np.uint8
    reds = (image[..., 0] > 180) & (image[..., 1] < 80) & (image[..., 2] < 80)
    assert 20 < reds.sum() < 0.5 * reds.size  # the points, on a light background
    assert isinstance(fig, go.Figure) and len(fig.data) == 1 + 2 * 9
    np.testing.assert_array_equal(fig.data[0].x, pts[0, :, 0])
    assert fig.layout.scene.xaxis.range == (-0.5, 0.5) and fig.layout.scene.camera.up.y == -1
    frustum = V.get_opencv_camera_frustum(poses[1, :3, :3], poses[1, :3, 3], scale=0.1, size=5, color=(0, 1, 0))
    corner = poses[1, :3, :3].numpy() @ (np.array([1, -1, 2]) * 0.1) + poses[1, :3, 3].numpy()
    assert frustum[0].line.color == "rgb(0, 255, 0)"
    np.testing.assert_allclose([frustum[0].x[1], frustum[0].y[1], frustum[0].z[1]], corner, atol=1e-12)
    assert fig.data[1 + 9].x == frustum[0].x  # the second camera's first ray
    with_image = V.get_opencv_camera_frustum(np.eye(3), np.zeros(3), image=np.full((4, 4, 3), 255, np.uint8))
    assert len(with_image) == 10 and with_image[-1].facecolor == ("rgb(255, 255, 255)",) * 2

    # downsample: ids drawn by torch.randint from the global generator, as the official.
    torch.manual_seed(11)
    _, small = V.get_point_cloud_image(pts, downsample=50, width=80)
    torch.manual_seed(11)
    np.testing.assert_array_equal(small.data[0].x, pts[0, torch.randint(0, 400, (50,)).numpy(), 0])
    html = tmp_path / "cloud.html"
    V.save_point_cloud_html(pts, camera_poses=poses, camera_colors="black", html_file=str(html))
    text = html.read_text()
    assert "cdn.plot.ly" in text and text.count('"mode":"lines"') == 2 * 8  # 4 rays, 4 edges each


def test_visualize_nemo(V):
    pytest.importorskip("plotly")
    S = 16
    images = torch.rand(1, 2, 3, S, S)
    out = decoder_output(1, 2, S, 3)
    nemo = {"surface_points": torch.rand(1, 50, 3) - 0.5, "features_3d": torch.rand(1, 50, 8)}
    picture = V.visualize_nemo(images, nemo, out, conf=1.5)
    mosaic = V.get_prediction_image_from_decoder_output(images, out)[0]
    side = int(round(2 * S * 4 / 3))
    assert picture.shape == (2 * S, side + mosaic.shape[1] + side, 3)
    np.testing.assert_array_equal(picture[:, side:side + mosaic.shape[1]], mosaic)

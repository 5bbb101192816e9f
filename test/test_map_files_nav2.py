"""ROS's own map and graph files: nav2 map_server YAML + image, nav2_route GeoJSON, export-map.

The hand-made files follow the published formats (nav2_map_server's loadMapYaml/loadMapFromFile,
nav2_route's GeoJsonGraphFileLoader and its sample_graph.geojson), not our writers.
"""
import json
import math

import cv2
import numpy as np
import pytest

from monet_ros import cli
from monet_ros.navigation import map_files
from monet_ros.navigation.localisation import OccupancyMap, ScanLocaliser
from monet_ros.navigation.route_tracker import RouteTracker
from monet_ros.sim.lidar import Lidar
from monet_ros.sim.world import load_world

YAML = ('image: {image}\nmode: {mode}\nresolution: 0.1\norigin: [-1.0, 2.0, 0.0]\n'
        'negate: {negate}\noccupied_thresh: 0.65\nfree_thresh: 0.25\n')
# Pixels of the 3 x 4 test image, top row first (the top row is the highest y).
PIXELS = np.array([[0, 100, 200, 255],
                   [30, 128, 220, 254],
                   [10, 90, 160, 240]], dtype=np.uint8)


def nav2_cell(channels, alpha, mode, negate, occ_th=0.65, free_th=0.25):
    """One pixel as nav2_map_server's loadMapFromFile computes it (8-bit channels)."""
    values = list(channels)
    if mode == 'trinary' and alpha is not None:
        values.append(alpha)
    shade = sum(values) / len(values) / 255.0
    occ = shade if negate else 1.0 - shade
    if mode == 'raw':
        v = math.floor(shade * 255 + 0.5)
        return v if 0 <= v <= 100 else -1
    if mode == 'scale' and alpha is not None and alpha != 255:
        return -1
    if occ_th < occ:
        return 100
    if occ < free_th:
        return 0
    if mode == 'scale':
        return int(np.rint((occ - free_th) / (occ_th - free_th) * 100.0))
    return -1


def expected_grid(image, alpha, mode, negate):
    """The grid map_server publishes: nav2_cell per pixel, rows flipped (row 0 = lowest y)."""
    h, w = image.shape[:2]
    out = np.zeros((h, w), dtype=np.int64)
    for y in range(h):
        for x in range(w):
            px = image[y, x]
            channels = [int(px)] * 3 if np.ndim(px) == 0 else [int(c) for c in px]
            a = None if alpha is None else int(alpha[y, x])
            out[h - y - 1, x] = nav2_cell(channels, a, mode, negate)
    return out


def write_pgm_p5(path, pixels):
    h, w = pixels.shape
    path.write_bytes(b'P5\n%d %d\n255\n' % (w, h) + pixels.tobytes())


def write_map(tmp_path, image_name, mode='trinary', negate=0, name='m.yaml'):
    path = tmp_path / name
    path.write_text(YAML.format(image=image_name, mode=mode, negate=negate))
    return path


# ----- export-map: the world's own map and graph, through ROS's formats -------------------------

@pytest.fixture(scope='module')
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp('export')
    assert cli.main(['export-map', 'env1', '--out', str(out), '--seed', '0']) == 0
    return out


@pytest.mark.slow
def test_export_map_writes_map_saver_files(exported):
    """The YAML has map_saver's keys; the PGM is P5 with 0 / 254 and the top row highest y."""
    text = (exported / 'env1.yaml').read_text()
    for line in ('image: env1.pgm', 'mode: trinary', 'resolution: 0.05', 'negate: 0',
                 'occupied_thresh: 0.65', 'free_thresh: 0.25'):
        assert line in text.splitlines()
    grid = load_world('env1', seed=0).occupancy_grid(0.05)
    assert f'origin: [{grid.origin_x!r}, {grid.origin_y!r}, 0]' in text
    raw = (exported / 'env1.pgm').read_bytes()
    rows, cols = grid.data.shape
    header = b'P5\n%d %d\n255\n' % (cols, rows)
    assert raw.startswith(header)
    pixels = np.frombuffer(raw[len(header):], np.uint8).reshape(rows, cols)
    assert set(np.unique(pixels)) <= {0, 254}
    np.testing.assert_array_equal(pixels[::-1] == 0, grid.occupied)
    loaded = map_files.load_map_server_map(exported / 'env1.yaml')
    np.testing.assert_array_equal(loaded.data, grid.data)


@pytest.mark.slow
def test_export_map_localises_as_the_world(exported):
    """The same scans on the world's grid and on the loaded map_server map: poses within 1 cm."""
    world = load_world('env1', seed=0)
    own = OccupancyMap.from_occupancy_grid(world.occupancy_grid(0.05))
    loaded = map_files.load_occupancy_map(exported / 'env1.yaml')
    assert loaded.resolution == own.resolution and np.allclose(loaded.origin, own.origin)
    lidar = Lidar(world)
    start = np.asarray(world.spawn_pose('start'), dtype=float)
    a, b = ScanLocaliser(own, initial_pose=start), ScanLocaliser(loaded, initial_pose=start)
    worst, worst_truth = 0.0, 0.0
    for k in range(40):
        truth = start + np.array([0.15 * k, 0.02 * math.sin(k / 5), 0.05 * math.sin(k / 7)])
        s = lidar.scan(truth)
        kw = dict(range_min=s.range_min, range_max=s.range_max, stamp=0.025 * k)
        pa = a.update(s.ranges, s.angle_min, s.angle_increment, **kw).pose
        pb = b.update(s.ranges, s.angle_min, s.angle_increment, **kw).pose
        worst = max(worst, float(np.hypot(*(pa[:2] - pb[:2]))), abs(pa[2] - pb[2]))
        worst_truth = max(worst_truth, float(np.hypot(*(pb[:2] - truth[:2]))))
    print(f'world grid vs map_server map: {worst:.2e} (m or rad); vs truth {worst_truth:.3f} m')
    assert worst < 0.01
    assert worst_truth < 0.1


def test_export_map_routes_as_the_world(exported):
    """The nav2_route GeoJSON loads back to the world's road graph: nodes, roads, routes."""
    world = load_world('env1', seed=0)
    own = world.road_graph()
    doc = json.loads((exported / 'env1_graph.geojson').read_text())
    assert doc['type'] == 'FeatureCollection'
    edges = [f['properties'] for f in doc['features']
             if f['geometry']['type'] == 'MultiLineString']
    assert len(edges) == 2 * own.num_edges
    assert {e['id'] for e in edges} == set(range(own.num_nodes, own.num_nodes + len(edges)))
    loaded = map_files.load_road_graph(exported / 'env1_graph.geojson')
    assert np.max(np.abs(loaded.nodes - own.nodes)) < 0.01
    assert {tuple(sorted(e)) for e in loaded.edges.tolist()} == \
        {tuple(sorted(e)) for e in own.edges.tolist()}
    for pose, goal in (((3.0, 1.0, 0.0), 5), ((3.0, 1.0, 0.0), 6), ((40.0, 8.0, 1.0), 0),
                       ((28.0, 12.0, 0.0), own.num_nodes - 1)):
        r0, r1 = own.route(pose, goal), loaded.route(pose, goal)
        assert r0.node_path == r1.node_path
        assert abs(r0.length - r1.length) < 0.01
        np.testing.assert_allclose(r0.points, r1.points, atol=0.01)
    t0, t1 = RouteTracker(own), RouteTracker(loaded)
    assert t0.set_goal((70.2, 1.1)) == t1.set_goal((70.2, 1.1))


# ----- map_server files laid out by hand ---------------------------------------------------------

@pytest.mark.parametrize('negate', [0, 1])
def test_trinary_pgm_cell_by_cell_with_row_flip(tmp_path, negate):
    """P5 PGM, trinary, negate 0 and 1: each cell as nav2's formula says, top row = highest y."""
    write_pgm_p5(tmp_path / 'm.pgm', PIXELS)
    m = map_files.load_map_server_map(write_map(tmp_path, 'm.pgm', negate=negate))
    np.testing.assert_array_equal(m.data, expected_grid(PIXELS, None, 'trinary', negate))
    assert m.data.dtype == np.int8 and m.origin == (-1.0, 2.0, 0.0) and m.resolution == 0.1
    if negate == 0:
        # Known answers: black occupied, light free, 90 and 128 grey unknown; row 0 = bottom.
        assert m.data[0].tolist() == [100, -1, -1, 0]       # image row 2: 10, 90, 160, 240
        assert m.data[2].tolist() == [100, -1, 0, 0]        # image row 0: 0, 100, 200, 255
    else:
        assert m.data[2].tolist() == [0, -1, 100, 100]      # white is occupied
    occ = map_files.load_occupancy_map(tmp_path / 'm.yaml')
    np.testing.assert_array_equal(occ.occupied, m.data == 100)   # unknown is not a wall
    np.testing.assert_allclose(occ.origin, (-1.0, 2.0))


def test_scale_and_raw_modes(tmp_path):
    """scale: between the thresholds linearly 0..100; raw: the value when 0..100, else -1."""
    write_pgm_p5(tmp_path / 'm.pgm', PIXELS)
    for mode in ('scale', 'raw'):
        m = map_files.load_map_server_map(write_map(tmp_path, 'm.pgm', mode=mode))
        np.testing.assert_array_equal(m.data, expected_grid(PIXELS, None, mode, 0))
    m = map_files.load_map_server_map(write_map(tmp_path, 'm.pgm', mode='scale'))
    # 128: occ = 127/255 = 0.498 -> rint((0.498 - 0.25) / 0.4 * 100) = 62; 90: 0.647 -> 99.
    assert m.data[1, 1] == 62 and m.data[0, 1] == 99
    occ = map_files.load_occupancy_map(tmp_path / 'm.yaml')
    np.testing.assert_array_equal(occ.occupied, m.data >= 50)
    m = map_files.load_map_server_map(write_map(tmp_path, 'm.pgm', mode='raw'))
    assert m.data[2].tolist() == [0, 100, -1, -1] and m.data[0, 0] == 10


def test_png_grey_rgb_and_rgba(tmp_path):
    """PNG (cv2.imwrite): grey; RGB averaged; RGBA: alpha averaged in (trinary), -1 (scale)."""
    cv2.imwrite(str(tmp_path / 'grey.png'), PIXELS)
    m = map_files.load_map_server_map(write_map(tmp_path, 'grey.png'))
    np.testing.assert_array_equal(m.data, expected_grid(PIXELS, None, 'trinary', 0))

    rgb = np.stack([PIXELS, 255 - PIXELS, np.full_like(PIXELS, 40)], axis=2)
    rgb[0, 0] = (0, 30, 60)                      # mean 30: occ 0.88 -> occupied
    cv2.imwrite(str(tmp_path / 'rgb.png'), rgb[:, :, ::-1])   # cv2 writes BGR
    for mode in ('trinary', 'scale', 'raw'):
        m = map_files.load_map_server_map(write_map(tmp_path, 'rgb.png', mode=mode))
        np.testing.assert_array_equal(m.data, expected_grid(rgb, None, mode, 0))
    assert map_files.load_map_server_map(write_map(tmp_path, 'rgb.png')).data[2, 0] == 100

    alpha = np.full(PIXELS.shape, 255, np.uint8)
    alpha[1, 2] = 0
    alpha[2, 3] = 128
    rgba = np.dstack([rgb, alpha])
    cv2.imwrite(str(tmp_path / 'rgba.png'), rgba[:, :, [2, 1, 0, 3]])
    for mode in ('trinary', 'scale', 'raw'):
        m = map_files.load_map_server_map(write_map(tmp_path, 'rgba.png', mode=mode))
        np.testing.assert_array_equal(m.data, expected_grid(rgb, alpha, mode, 0))
    scale = map_files.load_map_server_map(write_map(tmp_path, 'rgba.png', mode='scale'))
    assert scale.data[1, 2] == -1 and scale.data[0, 3] == -1   # transparent: unknown


def test_ascii_pgm_with_comments_and_absolute_image(tmp_path):
    """P2 with comment lines (as GIMP writes it); an absolute image path also works."""
    lines = ['P2', '# CREATOR: GIMP PNM Filter Version 1.1', '4 3', '# maxval next', '255']
    lines += [' '.join(str(v) for v in row) for row in PIXELS]
    (tmp_path / 'ascii.pgm').write_text('\n'.join(lines) + '\n')
    m = map_files.load_map_server_map(write_map(tmp_path, str(tmp_path / 'ascii.pgm')))
    np.testing.assert_array_equal(m.data, expected_grid(PIXELS, None, 'trinary', 0))


def test_mode_defaults_to_trinary_and_negate_may_be_bool(tmp_path):
    """mode is optional (trinary); negate: true is read as nav2 reads it (int, else bool)."""
    write_pgm_p5(tmp_path / 'm.pgm', PIXELS)
    path = tmp_path / 'm.yaml'
    path.write_text('image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: true\n'
                    'occupied_thresh: 0.65\nfree_thresh: 0.25\n')
    m = map_files.load_map_server_map(path)
    assert m.mode == 'trinary'
    np.testing.assert_array_equal(m.data, expected_grid(PIXELS, None, 'trinary', 1))


def test_map_errors_are_one_line_naming_file_and_field(tmp_path):
    """Missing image, missing key, bad thresholds, mode, negate, origin: one line each."""
    write_pgm_p5(tmp_path / 'm.pgm', PIXELS)
    good = YAML.format(image='m.pgm', mode='trinary', negate=0)
    cases = [
        (good.replace('m.pgm', 'gone.pgm'), r'bad\.yaml: image .*gone\.pgm does not exist'),
        (good.replace('free_thresh: 0.25\n', ''), r'bad\.yaml: lacks free_thresh'),
        (good.replace('occupied_thresh: 0.65', 'occupied_thresh: 1.5'),
         r'bad\.yaml: occupied_thresh must be in \[0, 1\], got 1\.5'),
        (good.replace('free_thresh: 0.25', 'free_thresh: -0.1'),
         r'bad\.yaml: free_thresh must be in \[0, 1\], got -0\.1'),
        (good.replace('free_thresh: 0.25', 'free_thresh: 0.7'),
         r'bad\.yaml: free_thresh \(0\.7\) must be below occupied_thresh'),
        (good.replace('mode: trinary', 'mode: Trinary'), r'bad\.yaml: mode must be one of'),
        (good.replace('negate: 0', 'negate: 2'), r'bad\.yaml: negate must be 0 or 1'),
        (good.replace('[-1.0, 2.0, 0.0]', '[-1.0, 2.0]'), r'bad\.yaml: origin must be \[x, y'),
        (good.replace('[-1.0, 2.0, 0.0]', '[-1.0, 2.0, 0.5]'), r'bad\.yaml: a rotated origin'),
        (good.replace('resolution: 0.1', 'resolution: 0'), r'bad\.yaml: resolution must be'),
        ('resolution: 0.1\n', r'bad\.yaml has neither image .* nor grid'),
    ]
    for text, pattern in cases:
        (tmp_path / 'bad.yaml').write_text(text)
        with pytest.raises(map_files.MapFileError, match=pattern) as info:
            map_files.load_occupancy_map(tmp_path / 'bad.yaml')
        assert '\n' not in str(info.value)
    (tmp_path / 'junk.png').write_bytes(b'not an image')
    (tmp_path / 'bad.yaml').write_text(good.replace('m.pgm', 'junk.png'))
    with pytest.raises(map_files.MapFileError, match=r'junk\.png is unreadable'):
        map_files.load_occupancy_map(tmp_path / 'bad.yaml')
    (tmp_path / 'short.pgm').write_bytes(b'P5\n4 3\n255\n' + bytes(5))
    (tmp_path / 'bad.yaml').write_text(good.replace('m.pgm', 'short.pgm'))
    with pytest.raises(map_files.MapFileError, match=r'short\.pgm: PGM data is truncated'):
        map_files.load_occupancy_map(tmp_path / 'bad.yaml')


def test_npy_map_still_loads(tmp_path):
    """The project's own .npy + YAML map is still recognised (by its grid key)."""
    grid = np.zeros((6, 8), np.int8)
    grid[0] = 100
    path = map_files.save_occupancy_map(tmp_path / 'own.yaml', grid, resolution=0.1,
                                        origin=(1.0, 2.0))
    occ = map_files.load_occupancy_map(path)
    assert occ.occupied[0].all() and not occ.occupied[1:].any()


def test_save_map_server_map_trinary_pixels(tmp_path):
    """Our writer: nav_msgs values -> map_saver's 0 / 254 / 205, flipped; they load back."""
    grid = np.array([[-1, 0, 25, 26], [64, 65, 100, 0]], np.int8)   # row 0 is the lowest y
    path = map_files.save_map_server_map(tmp_path / 'w.yaml', grid, resolution=0.5,
                                         origin=(1.25, -3.5))
    raw = (tmp_path / 'w.pgm').read_bytes()
    pixels = np.frombuffer(raw[len(b'P5\n4 2\n255\n'):], np.uint8).reshape(2, 4)
    assert pixels.tolist() == [[205, 0, 0, 254], [205, 254, 254, 205]]
    m = map_files.load_map_server_map(path)
    assert m.origin == (1.25, -3.5, 0.0) and m.resolution == 0.5
    # map_saver's unknown 205 reloads as free with its free_thresh 0.25 (as in nav2).
    assert m.data.tolist() == [[0, 0, 0, 0], [0, 100, 100, 0]]


# ----- nav2_route GeoJSON laid out by hand -------------------------------------------------------

def feature_point(node_id, x, y, **props):
    return {'type': 'Feature', 'properties': {'id': node_id, **props},
            'geometry': {'type': 'Point', 'coordinates': [x, y]}}


def feature_edge(edge_id, start, end, coords=None, kind='MultiLineString', **props):
    geometry = {'type': kind}
    if coords is not None:
        geometry['coordinates'] = coords
    return {'type': 'Feature', 'properties': {'id': edge_id, 'startid': start, 'endid': end,
                                              **props}, 'geometry': geometry}


def sample_graph():
    """A T of roads in the style of nav2's sample_graph.geojson (properties on all features)."""
    stop = {'stop': {'metadata': {'wait_for': 5.0}, 'trigger': 'NODE', 'type': 'stop'}}
    door = {'open_door': {'metadata': {'door_id': 54, 'service_name': 'open_door'},
                          'trigger': 'ON_ENTER', 'type': 'open_door'}}
    region = {'region': {'properties': {'class_type': 'living_room'},
                         'x_values': [1.0, -1.0], 'y_values': [1.0, -1.0]}}
    return {
        'type': 'FeatureCollection', 'name': 'graph',
        'crs': {'properties': {'name': 'urn:ogc:def:crs:EPSG::3857'}, 'type': 'name'},
        'features': [
            feature_point(10, 0.0, 0.0, frame='map', metadata=region, operations=stop),
            feature_point(11, 10.0, 0.0, frame='map'),
            feature_point(12, 20.0, 0.0),
            feature_point(13, 10.0, 8.0, frame='map'),
            # Two-way road 10 <-> 11, as two directed edges with properties.
            feature_edge(20, 10, 11, [[[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]]], cost=10.0,
                         overridable=False, metadata={'aisle_number': 14,
                                                      'speed_limit': 0.85}, operations=door),
            feature_edge(21, 11, 10, cost=0.0, overridable=True),
            # Two-way 11 <-> 12 as LineStrings, and a duplicate edge (as turtlebot3_graph has).
            feature_edge(22, 11, 12, [[10.0, 0.0], [20.0, 0.0]], kind='LineString'),
            feature_edge(23, 12, 11, [[20.0, 0.0], [10.0, 0.0]], kind='LineString'),
            feature_edge(24, 12, 11),
            # Two-way 11 <-> 13.
            feature_edge(25, 11, 13, [[[10.0, 0.0], [10.0, 8.0]]]),
            feature_edge(26, 13, 11, [[[10.0, 8.0], [10.0, 0.0]]]),
            # Something nav2_route ignores.
            {'type': 'Feature', 'properties': {'name': 'zone'},
             'geometry': {'type': 'Polygon', 'coordinates': [[[0, 0], [1, 0], [1, 1], [0, 0]]]}},
        ]}


def test_geojson_graph_with_properties_and_two_way_roads(tmp_path, recwarn):
    """Points -> nodes in file order, directed pairs -> one road each; properties ignored."""
    path = tmp_path / 'g.geojson'
    path.write_text(json.dumps(sample_graph(), indent=4))
    g = map_files.load_road_graph(path)
    assert g.nodes.tolist() == [[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [10.0, 8.0]]
    assert sorted(tuple(sorted(e)) for e in g.edges.tolist()) == [(0, 1), (1, 2), (1, 3)]
    assert not [w for w in recwarn if issubclass(w.category, map_files.MapFileWarning)]
    route = g.route((2.0, 0.1, 0.0), 3)
    assert route.node_path == (1, 3) and route.length == pytest.approx(16.0, abs=0.01)
    # Also recognised by content under a .json name, and as a build-dataset --world.
    (tmp_path / 'g.json').write_text(path.read_text())
    assert map_files.load_road_graph(tmp_path / 'g.json').num_edges == 3
    assert map_files.is_road_graph_file(path)
    assert not map_files.is_road_graph_file('env1')


def test_geojson_one_way_edge_warns_once(tmp_path):
    """An edge without its reverse is kept as a road, with one warning naming its id."""
    doc = sample_graph()
    doc['features'] = [f for f in doc['features'] if f['properties'].get('id') != 26]
    path = tmp_path / 'oneway.geojson'
    path.write_text(json.dumps(doc))
    with pytest.warns(map_files.MapFileWarning, match=r'oneway\.geojson: 1 one-way .*id 25\)'):
        g = map_files.load_road_graph(path)
    assert g.num_edges == 3


def test_geojson_bent_edge_routes_on_its_nodes_with_one_warning(tmp_path):
    """A polyline that bends is read as nav2_route reads it: the car routes node to node."""
    doc = sample_graph()
    for k in (9, 10):  # both directions of id 25 / 26 drawn with a 3 m bend
        doc['features'][k]['geometry']['coordinates'] = [[[10.0, 0.0], [13.0, 4.0],
                                                         [10.0, 8.0]]]
    path = tmp_path / 'bent.geojson'
    path.write_text(json.dumps(doc))
    with pytest.warns(map_files.MapFileWarning) as record:
        g = map_files.load_road_graph(path)
    bends = [str(w.message) for w in record if 'bend' in str(w.message)]
    assert len(bends) == 1 and 'bent.geojson: 2 edge(s) (id 25, 26) bend more than' in bends[0]
    assert g.num_edges == 3


def test_self_loop_edge_is_skipped_with_one_warning(tmp_path):
    """nav2's AWS depot graph has an edge from a node to itself: nav2_route loads it, so do we.

    The graph is written in that file's style: EPSG:3857 crs, edges as MultiLineStrings with no
    coordinates at all, cost and overridable on every edge.
    """
    doc = sample_graph()
    for feature in doc['features']:
        if feature['geometry']['type'] == 'MultiLineString':
            feature['geometry'].pop('coordinates', None)
    doc['features'].append(feature_edge(27, 13, 13, cost=0.0, overridable=True))
    doc['features'][-1]['geometry'].pop('coordinates', None)
    path = tmp_path / 'depot.geojson'
    path.write_text(json.dumps(doc, indent=4))
    with pytest.warns(map_files.MapFileWarning) as record:
        g = map_files.load_road_graph(path)
    loops = [str(w.message) for w in record if 'same node' in str(w.message)]
    assert len(loops) == 1
    assert 'depot.geojson: 1 edge(s) that start and end at the same node (id 27) are skipped' in (
        loops[0])
    assert sorted(tuple(sorted(e)) for e in g.edges.tolist()) == [(0, 1), (1, 2), (1, 3)]


def test_graph_errors_are_one_line_naming_file_and_feature(tmp_path):
    """Unknown startid, missing startid, not a FeatureCollection, bad coordinates, frame."""
    def broken(change):
        doc = sample_graph()
        change(doc)
        return doc

    def set_prop(k, key, value):
        return lambda doc: doc['features'][k]['properties'].__setitem__(key, value)
    cases = [
        (broken(set_prop(5, 'startid', 99)),
         r'g\.geojson: feature 5 \(MultiLineString, id 21\): startid 99 is not the id of any '
         r'Point feature'),
        (broken(lambda d: d['features'][6]['properties'].pop('endid')),
         r'g\.geojson: feature 6 \(LineString\) has no endid'),
        (broken(lambda d: d['features'][4]['properties'].pop('startid')),
         r'g\.geojson: feature 4 \(MultiLineString\) has no startid'),
        (broken(set_prop(2, 'id', 'twelve')), r'feature 2 \(Point\): id must be an integer'),
        (broken(set_prop(2, 'id', 10)), r'feature 2 \(Point\): node id 10 is used twice'),
        (broken(set_prop(3, 'frame', 'odom')), r"feature 3 \(Point\), id 13: frame 'odom'"),
        (broken(lambda d: d['features'][9]['geometry'].__setitem__(
            'coordinates', [[[10.0, 0.0], ['a', 4.0]]])),
         r'feature 9 \(MultiLineString, id 25\): coordinates must be lists of \[x, y\] points'),
        (broken(lambda d: d.__setitem__('type', 'Feature')),
         r"g\.geojson: not a GeoJSON FeatureCollection \(type 'Feature'\)"),
        (broken(lambda d: d.__setitem__('features', d['features'][:4])),
         r'g\.geojson: the graph needs Point features .* found 4 and 0'),
        (broken(lambda d: d['features'][0].pop('geometry')),
         r'g\.geojson: feature 0 has no geometry type'),
    ]
    path = tmp_path / 'g.geojson'
    for doc, pattern in cases:
        path.write_text(json.dumps(doc))
        with pytest.raises(map_files.MapFileError, match=pattern) as info:
            map_files.load_road_graph(path)
        assert '\n' not in str(info.value)
    path.write_text('{"type": "FeatureCollection", "features": [')
    with pytest.raises(map_files.MapFileError, match=r'g\.geojson is not valid JSON') as info:
        map_files.load_road_graph(path)
    assert '\n' not in str(info.value)
    path.write_text(json.dumps([1, 2]))
    with pytest.raises(map_files.MapFileError, match=r'g\.geojson must hold a mapping'):
        map_files.load_road_graph(path)


def test_yaml_graph_still_loads(tmp_path):
    """The project's own graph YAML is still recognised."""
    path = tmp_path / 'g.yaml'
    path.write_text('nodes: [[0, 0], [1, 0], [1, 1]]\nedges: [[0, 1], [1, 2]]\n')
    assert map_files.load_road_graph(path).num_edges == 2
    assert map_files.is_road_graph_file(path)


def test_build_dataset_world_takes_a_geojson_graph(tmp_path):
    """build-dataset's world may be a nav2_route graph: a broken one is reported as such."""
    from monet_ros.bags.messages import BagError
    from monet_ros.training.build_dataset import build_dataset, DatasetConfig, DatasetError
    doc = sample_graph()
    doc['features'][5]['properties']['startid'] = 99
    path = tmp_path / 'g.geojson'
    path.write_text(json.dumps(doc))
    with pytest.raises(DatasetError, match=r'g\.geojson: feature 5'):
        build_dataset([tmp_path / 'no_bag'], tmp_path / 'out', DatasetConfig(world=str(path)))
    path.write_text(json.dumps(sample_graph()))
    with pytest.raises(BagError) as info:   # the graph loads; the bag is what is missing
        build_dataset([tmp_path / 'no_bag'], tmp_path / 'out', DatasetConfig(world=str(path)))
    assert 'no_bag' in str(info.value) and 'geojson' not in str(info.value)


# ----- the nodes take these files through their existing parameters -----------------------------

@pytest.mark.slow
def test_pose_and_topology_map_nodes_load_ros_files(exported):
    """pose: map_file = the map_server YAML; topology_map: graph_file = the GeoJSON."""
    import time

    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from ros_harness import NodeProcess, Probe
    from sensor_msgs.msg import Image, LaserScan

    from monet_ros.nodes import conversions as conv
    from monet_ros.nodes import qos

    world = load_world('env1', seed=0)
    lidar = Lidar(world)
    pose = (3.0, 1.0, 0.0)
    pose_params = {'map_file': str(exported / 'env1.yaml'), 'use_initial_pose': True,
                   'initial_x': pose[0], 'initial_y': pose[1], 'initial_yaw': pose[2]}
    graph_params = {'graph_file': str(exported / 'env1_graph.geojson'), 'use_goal': True,
                    'goal_x': 70.2, 'goal_y': 1.1}
    with Probe('nav2_files_probe') as probe:
        probe.subscribe(PoseStamped, '/localization/pose', qos.SENSOR)
        probe.subscribe(Image, '/topology_map', qos.SENSOR)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        scans = probe.publisher(LaserScan, '/scan', qos.SENSOR)
        with NodeProcess('pose', params=pose_params) as pose_node, \
                NodeProcess('topology_map', params=graph_params) as map_node:
            assert probe.wait_for(lambda: scans.get_subscription_count() > 0, 20.0), \
                pose_node.output
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline and not (probe.messages('/localization/pose')
                                                       and probe.messages('/topology_map')):
                s = lidar.scan(pose)
                stamp = probe.node.get_clock().now().nanoseconds
                scans.publish(conv.scan_to_msg(
                    s.ranges, angle_min=s.angle_min, angle_increment=s.angle_increment,
                    range_min=s.range_min, range_max=s.range_max, stamp_ns=stamp))
                time.sleep(0.1)
            poses = probe.messages('/localization/pose')
            assert poses, pose_node.output
            assert probe.messages('/topology_map'), map_node.output
            x, y, _, _ = conv.msg_to_pose(poses[-1])
            assert math.hypot(x - pose[0], y - pose[1]) < 0.1
            assert pose_node.alive() and map_node.alive()
    assert 'env1.yaml' in pose_node.output
    assert 'env1_graph.geojson: 16 nodes, 21 edges' in map_node.output

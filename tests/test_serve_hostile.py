"""The policy server against hostile and broken requests: a generated corpus of malformed requests (each
answered ``bad_request`` / ``bad_message`` naming the field, never ``internal``), msgpack limits with bounded
memory (in a subprocess under RLIMIT_AS), repeated auth headers, preparation outside inference, the bounded
instruction-feature cache, and dynamic batching that does not change answers."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
import textwrap
import threading
from dataclasses import replace

import msgpack
import numpy as np
import pytest
import torch
from fixtures_data import camera, scene_observation
from fixtures_models import tiny_model
from fixtures_processes import running, stop
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from act3d.errors import InputError
from act3d.model import language
from act3d.model.ghost_points import sample_in_ball, sample_in_box
from act3d.policy import Act3DPolicy
from act3d.real_robot import wire
from act3d.real_robot.client import PolicyClient
from act3d.real_robot.serve import PolicyServer, model_workspace
from act3d.types import Observation

CAMERAS = ["front", "left"]
SIZE = 32
DELETE = object()  # a mutation that removes the key


@pytest.fixture(scope="module")
def policy():
    return Act3DPolicy(tiny_model(CAMERAS, SIZE))


def observation(instruction: str = "touch the red box", ee_position=(0.4, 0.0, 0.3)) -> Observation:
    return scene_observation(SIZE, instruction, ee_position, CAMERAS)


def base_request() -> dict:
    return wire.unpack(wire.pack(wire.encode_observation(observation())))


def array_map(dtype="|u1", shape=(SIZE, SIZE, 3), data=None) -> dict:
    """A hand-made ``__ndarray__`` map (data defaults to the right number of zero bytes for dtype "|u1")."""
    return {"__ndarray__": True, "dtype": dtype, "shape": list(shape),
            "data": bytes(int(np.prod(shape))) if data is None else data}


def mutate(request: dict, path: tuple, value) -> dict:
    request = copy.deepcopy(request)
    node = request
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return request


@pytest.fixture(scope="module")
def server(policy):
    srv = PolicyServer(policy, workspace=model_workspace(policy))  # answer() only: no socket needed
    yield srv
    srv.shutdown()


def ask(server: PolicyServer, request) -> dict:
    return wire.unpack(server.answer(request if isinstance(request, bytes | str) else wire.pack(request)))


# ----------------------------------------------------------------------------------------------
# The corpus: (id, path, value, field). Every entry is one malformed field of an otherwise valid request.
# ----------------------------------------------------------------------------------------------

NAN3 = [0.1, float("nan"), 0.2]
ROT = np.eye(4)
CAM = ("cameras", "front")
F = "cameras['front']"


def _corpus() -> list[tuple[str, tuple, object, str]]:
    K, T = camera("front", SIZE)
    cases = []
    for value in (DELETE, 5, "predictx", b"predict", ["predict"], np.array([1, 2]), None, {"a": 1}):
        cases.append(("type", ("type",), value, "type"))
    for value in (1.5, [1], {"a": 1}, b"x", "x" * 129, True, np.zeros(2)):
        cases.append(("id", ("id",), value, "id"))
    for value in (DELETE, {}, [], "front", 5, [{"rgb": 1}], None):
        cases.append(("cameras", ("cameras",), value, "cameras"))
    for value in (5, "x", [], None, [1, 2]):
        cases.append(("camera", CAM, value, F))
    cases.append(("camera_missing_left", ("cameras", "left"), DELETE, "cameras"))
    cases.append(("camera_extra_garbage", ("cameras", "top"), {"rgb": 1}, "cameras['top'].depth"))
    cases.append(("camera_name_empty", ("cameras", ""), {}, "cameras['']"))
    cases.append(("camera_name_long", ("cameras", "c" * 101), {}, f"cameras[{wire._show('c' * 101)}]"))
    cases.append(("camera_name_bytes", ("cameras", b"front"), {}, "cameras[b'front']"))
    cases.append(("camera_name_int", ("cameras", 7), {}, "cameras[7]"))
    for key in wire._CAMERA_KEYS:
        cases.append((f"{key}_missing", (*CAM, key), DELETE, f"{F}.{key}"))
    cases.append(("camera_unknown", (*CAM, "exposure"), 3, f"{F}.exposure"))
    cases.append(("camera_unknown_bytes", (*CAM, b"rgb"), 3, f"{F}.b'rgb'"))
    rgb = [
        ("list", [[1, 2, 3]]), ("int", 5), ("str", "rgb"), ("float32", np.zeros((SIZE, SIZE, 3), np.float32)),
        ("2d", np.zeros((SIZE, SIZE), np.uint8)), ("4ch", np.zeros((SIZE, SIZE, 4), np.uint8)),
        ("0x0", np.zeros((0, 0, 3), np.uint8)), ("Hx0", np.zeros((SIZE, 0, 3), np.uint8)),
        ("4d", np.zeros((1, SIZE, SIZE, 3), np.uint8)), ("bool", np.zeros((SIZE, SIZE, 3), bool)),
        ("int64", np.zeros((SIZE, SIZE, 3), np.int64)),
        ("huge_dims", array_map(shape=(10**6, 10**6, 3), data=b"")),
        ("dims_over_2_31", array_map(shape=(2**40, 0, 3), data=b"")),
        ("negative_dim", array_map(shape=(-1, 3), data=b"")),
        ("9_dims", array_map(shape=(1,) * 9, data=b"\x00")),
        ("str_dim", array_map(shape=("32", 32, 3), data=bytes(3072))),
        ("bool_dim", array_map(shape=(True, 1, 3), data=bytes(3))),
        ("shape_not_list", {**array_map(), "shape": 3072}),
        ("object_dtype", array_map(dtype="|O", shape=(1,), data=bytes(8))),
        ("complex_dtype", array_map(dtype="<c16", shape=(1,), data=bytes(16))),
        ("big_endian", array_map(dtype=">u2", shape=(1,), data=bytes(2))),
        ("structured_dtype", array_map(dtype="u1,u1", shape=(1,), data=bytes(2))),
        ("dtype_int", {**array_map(), "dtype": 5}), ("dtype_long", {**array_map(), "dtype": "u1" * 40}),
        ("data_str", {**array_map(), "data": "abc"}), ("data_missing", {"__ndarray__": True, "dtype": "|u1"}),
        ("data_short", array_map(data=b"123")),
    ]
    cases += [(f"rgb_{name}", (*CAM, "rgb"), value, f"{F}.rgb") for name, value in rgb]
    depth = [
        ("uint8", np.zeros((SIZE, SIZE), np.uint8)), ("float_as_mm", np.zeros((SIZE, SIZE), np.float32)),
        ("int32", np.zeros((SIZE, SIZE), np.int32)), ("3d", np.zeros((SIZE, SIZE, 1), np.uint16)),
        ("mismatch", np.zeros((SIZE - 1, SIZE), np.uint16)), ("1d", np.zeros(SIZE, np.uint16)),
        ("float16", array_map(dtype="<f2", shape=(SIZE, SIZE), data=bytes(2 * SIZE * SIZE))),
        ("list", [[1, 2], [3, 4]]), ("none", None),
    ]
    cases += [(f"depth_{name}", (*CAM, "depth"), value, f"{F}.depth") for name, value in depth]
    for name, value in (("array", np.array([1, 2])), ("int", 5), ("bytes", b"mm"), ("cm", "cm"), ("list", ["mm"]),
                        ("none", None)):
        cases.append((f"depth_unit_{name}", (*CAM, "depth_unit"), value, f"{F}.depth_unit"))
    bad_K = [
        ("3", np.ones(3)), ("1x3x3", K[None]), ("4x4", np.eye(4)), ("nan", np.full((3, 3), np.nan)),
        ("inf", K + [[0, 0, np.inf], [0, 0, 0], [0, 0, 0]]), ("zero_focal", K * [[0, 1, 1], [1, 1, 1], [1, 1, 1]]),
        ("negative_focal", K * [[-1, 1, 1], [1, 1, 1], [1, 1, 1]]), ("list", K.tolist()), ("str", "K"),
    ]
    cases += [(f"intrinsics_{name}", (*CAM, "intrinsics"), value, f"{F}.intrinsics") for name, value in bad_K]
    flipped = T.copy()
    flipped[:3, 0] *= -1
    bad_T = [
        ("1x4x4", T[None]), ("3x4", T[:3]), ("ones", np.ones((4, 4))), ("nan", T * np.nan), ("scaled", 2 * T),
        ("reflection", flipped), ("last_row", ROT + np.diag([0, 0, 0, 1.0])), ("list", T.tolist()),
        ("stack", np.stack([T, T])), ("int", 1),
    ]
    cases += [(f"extrinsics_{name}", (*CAM, "extrinsics"), value, f"{F}.extrinsics") for name, value in bad_T]
    for name, value in (("missing", DELETE), ("empty", ""), ("blank", "   "), ("int", 5), ("bytes", b"go"),
                        ("list", ["go"]), ("too_long", "x" * (wire.MAX_INSTRUCTION_CHARS + 1)), ("map", {"a": 1}),
                        ("array", np.zeros(3))):
        cases.append((f"instruction_{name}", ("instruction",), value, "instruction"))
    vectors = [("missing", DELETE), ("short", [1.0, 2.0]), ("long", [1.0, 2, 3, 4, 5]), ("nan", NAN3),
               ("inf", [float("inf"), 0, 0]), ("str", "abc"), ("str_list", ["1", "2", "3"]),
               ("bool_list", [True, False, True]), ("map", {"x": 1}), ("2d", np.zeros((1, 3))),
               ("nested", [[0.1, 0.2, 0.3]]), ("bool_array", np.zeros(3, bool)), ("bytes", b"abc")]
    cases += [(f"ee_position_{name}", ("ee_position",), value, "ee_position") for name, value in vectors]
    for name, value in (("missing", DELETE), ("not_unit", [0, 0, 0, 2.0]), ("zero", [0, 0, 0, 0.0]),
                        ("nan", [float("nan"), 0, 0, 1]), ("three", [0, 0, 1.0]), ("str", "q"),
                        ("five", np.zeros(5))):
        cases.append((f"ee_quat_{name}", ("ee_quat",), value, "ee_quat"))
    for name, value in (("missing", DELETE), ("str", "yes"), ("nan", float("nan")), ("inf", float("inf")),
                        ("negative", -0.1), ("above_one", 1.5), ("list", [1]), ("map", {}), ("bytes", b"1")):
        cases.append((f"gripper_open_{name}", ("gripper_open",), value, "gripper_open"))
    cases.append(("unknown_key", ("extra",), 1, "extra"))
    cases.append(("unknown_bytes_key", (b"extra",), 1, "b'extra'"))
    cases.append(("known_key_as_bytes", (b"cameras",), {}, "b'cameras'"))
    cases.append(("unknown_int_key", (5,), 1, "message[5]"))
    deep: object = 1
    for _ in range(wire.MAX_DEPTH + 2):
        deep = [deep]
    cases.append(("nested_too_deep", ("instruction",), deep, "instruction" + "[0]" * (wire.MAX_DEPTH - 1)))
    return cases


CORPUS = _corpus()


def test_the_corpus_is_large_and_covers_every_field():
    assert len(CORPUS) >= 80
    fields = {path[0] for _, path, _, _ in CORPUS} | {path[2] for _, path, _, _ in CORPUS if len(path) == 3}
    assert set(wire._PREDICT_KEYS) | set(wire._CAMERA_KEYS) <= fields


@pytest.mark.parametrize("case, path, value, field", CORPUS, ids=[c[0] for c in CORPUS])
def test_every_malformed_request_is_a_bad_request_naming_the_field(server, case, path, value, field):
    response = ask(server, mutate(base_request(), path, value))
    assert response["ok"] is False, case
    error = response["error"]
    assert (error["code"], error["field"]) == ("bad_request", field), error
    assert error["message"].startswith(field + ":"), error
    assert len(error["message"]) < 1000  # values are echoed abbreviated


def test_unknown_keys_mixing_bytes_and_str_are_named(server):
    request = {**base_request(), b"x": 1, "y": 2}
    assert ask(server, request)["error"]["field"] == "y"
    cam = {**base_request()["cameras"]["front"], b"x": 1, "y": 2}
    error = ask(server, mutate(base_request(), CAM, cam))["error"]
    assert (error["code"], error["field"]) == ("bad_request", f"{F}.y")


@pytest.mark.parametrize("payload, match", [
    (b"\xc1garbage", "not valid msgpack"),
    (wire.pack(base_request())[:-10], "not valid msgpack"),
    ("a text frame", "expected a binary msgpack message"),
    (msgpack.packb([1, 2]), "expected a msgpack map"),
    (msgpack.packb(None), "expected a msgpack map"),
    (msgpack.packb(msgpack.ExtType(1, b"xx")), "over a size limit"),
    (b"\x91" * 5000 + b"\xc0", "nested too deep"),
    (b"\xdd\x01\x00\x00\x00" + b"\x80" * 1000, "exceeds max_array_len"),
    (msgpack.packb([[{}] * 200] * 10), f"more than {wire.MAX_CONTAINERS} maps and arrays"),
    (msgpack.packb({"type": "predict", "instruction": "x" * (wire.MAX_STR_BYTES + 1)}), "exceeds max_str_len"),
    (msgpack.packb({"type": "predict", "ee_position": [0.0] * (wire.MAX_CONTAINER_LEN + 1)}), "max_array_len"),
    (msgpack.packb({str(i): i for i in range(wire.MAX_CONTAINER_LEN + 1)}), "max_map_len"),
    (msgpack.packb({"a": [1]}, use_bin_type=True)[:1] + b"\xa1\xff\x00", "not valid msgpack"),  # bad UTF-8
    (msgpack.packb({(1, 2): 3}), "not valid msgpack"),  # an array as a map key
])
def test_undecodable_or_oversized_messages_are_bad_messages(server, payload, match):
    error = ask(server, payload)["error"]
    assert (error["code"], error["field"]) == ("bad_message", "message"), error
    assert match in error["message"]


def test_odd_but_valid_shapes_and_the_pixel_limit(server, monkeypatch):
    K = np.array([[8.0, 0, 0.5], [0, 8.0, 0.5], [0, 0, 1]])
    for H, W in ((1, 1), (1, 300), (300, 1)):
        view = {"rgb": np.zeros((H, W, 3), np.uint8), "depth": np.full((H, W), 900, np.uint16), "depth_unit": "mm",
                "intrinsics": K, "extrinsics": base_request()["cameras"]["front"]["extrinsics"]}
        response = ask(server, mutate(base_request(), CAM, view))
        assert response["ok"] or response["error"]["code"] in ("bad_request", "out_of_workspace"), response
    monkeypatch.setattr(wire, "MAX_CAMERA_PIXELS", SIZE * SIZE - 1)
    error = ask(server, base_request())["error"]
    assert (error["code"], error["field"]) == ("bad_request", f"{F}.rgb") and "crop or resize" in error["message"]


# ----------------------------------------------------------------------------------------------
# Memory: decoding a max-size hostile message, in a subprocess under RLIMIT_AS
# ----------------------------------------------------------------------------------------------

MEMORY_PROBE = textwrap.dedent(r"""
    import json, resource, sys
    import msgpack
    from act3d.errors import FieldError
    from act3d.real_robot import wire
    assert "torch" not in sys.modules
    MiB = 2**20
    size = wire.DEFAULT_MAX_SIZE  # the largest message the server accepts by default
    kind = sys.argv[1]
    if kind == "flat_empty_maps":  # one array header claiming 64 Mi elements, then empty maps
        message = b"".join([b"\xdd", (size - 5).to_bytes(4, "big"), b"\x80" * (size - 5)])
    elif kind == "nested_empty_maps":  # the issue's 16 MiB of empty maps, 255 per array, three levels
        inner = b"\xdc\x00\xff" + b"\x80" * 255
        middle = b"\xdc\x00\xff" + inner * 255
        message = b"\xdc\x00\xff" + middle * 255
    elif kind == "deep":
        message = b"\x91" * size + b"\xc0"
    elif kind == "long_string":
        message = msgpack.packb({"type": "predict", "instruction": "x" * (size - 64)})
    elif kind == "many_strings":  # the most objects a max-size message within the limits decodes to
        message = msgpack.packb([[["s" * 240] * 255] * 250] * 4)  # 1,005 arrays, 255,000 distinct strings
    elif kind == "one_big_array":  # a legitimate-looking 64 MiB image
        message = wire.pack({"rgb": wire.np.zeros((size - 200) // 3 // 4096 * 4096 * 3, wire.np.uint8)})
    def status(key):  # bytes
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith(key + ":")) * 1024
    headroom = int(sys.argv[2]) * MiB
    resource.setrlimit(resource.RLIMIT_AS, (status("VmSize") + headroom, resource.RLIM_INFINITY))
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # reset the peak RSS (VmHWM) to the current RSS: building the message does not count
    before = status("VmRSS")
    try:
        wire.unpack(message)
        outcome = "decoded"
    except FieldError as err:
        outcome = str(err)
    grew = status("VmHWM") - before
    print(json.dumps({"outcome": outcome, "message_mb": len(message) / MiB, "peak_growth_mb": grew / MiB}))
""")


@pytest.mark.parametrize("kind, outcome, headroom_mb", [
    ("flat_empty_maps", "exceeds max_array_len", 64),
    ("nested_empty_maps", "more than 1024 maps and arrays", 64),
    ("deep", "nested too deep", 64),
    ("long_string", "exceeds max_str_len", 64),
    ("many_strings", "decoded", 150),
    ("one_big_array", "decoded", 200),  # the bin and the array copy: twice the message, once each
])
def test_decoding_a_max_size_hostile_message_stays_within_a_memory_bound(kind, outcome, headroom_mb):
    run = subprocess.run([sys.executable, "-c", MEMORY_PROBE, kind, str(headroom_mb)], capture_output=True,
                         text=True, timeout=60, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout)
    assert outcome in result["outcome"] and result["message_mb"] > 1, result
    assert result["peak_growth_mb"] < headroom_mb, result


# ----------------------------------------------------------------------------------------------
# Over a real socket: auth headers, preparation outside inference, batching
# ----------------------------------------------------------------------------------------------


def test_repeated_authorization_headers_get_401(policy):
    srv, thread = running(PolicyServer(policy, "127.0.0.1", 0, token="s3cret"))
    try:
        headers = [("Authorization", "Bearer s3cret"), ("Authorization", "Bearer s3cret")]
        with pytest.raises(InvalidStatus) as err:
            connect(srv.url, additional_headers=headers, proxy=None, open_timeout=10)
        assert err.value.response.status_code == 401
        assert b"2 Authorization headers" in err.value.response.body
        with PolicyClient(srv.url, token="s3cret", timeout=30) as client:  # one header: accepted
            assert client.server_info["max_instruction_chars"] == wire.MAX_INSTRUCTION_CHARS
    finally:
        stop(srv, thread)


def test_a_slow_request_being_prepared_does_not_hold_up_another_clients_inference(policy, monkeypatch):
    """A stands for the largest allowed message: its instruction encoding blocks until B has its answer.
    If preparation ran under inference (as before), B would wait for A and this would time out."""
    encoder = policy.model.text_encoder
    release, slow_started = threading.Event(), threading.Event()
    original = type(encoder)._encode_one

    def encode_one(self, text):
        if text.startswith("slow"):
            slow_started.set()
            assert release.wait(30), "B was never answered while A was being prepared"
        return original(self, text)

    monkeypatch.setattr(type(encoder), "_encode_one", encode_one)
    srv, thread = running(PolicyServer(policy, "127.0.0.1", 0, workspace=model_workspace(policy)))
    try:
        with PolicyClient(srv.url, timeout=60) as a, PolicyClient(srv.url, timeout=30) as b:
            b.predict(observation())  # B's instruction is now cached, as for a robot repeating its task
            slow = threading.Thread(target=lambda: a.predict(observation("slow " + "x" * 990)))
            slow.start()
            assert slow_started.wait(30)
            kp = b.predict(observation())
            release.set()
            slow.join(timeout=60)
            assert not slow.is_alive() and kp.info["batch_size"] == 1
    finally:
        release.set()
        stop(srv, thread)


def _concurrently(url: str, observations: list[Observation]) -> list:
    """Send each observation from its own connection at the same moment; returns keyposes or exceptions."""
    clients = [PolicyClient(url, timeout=60) for _ in observations]
    barrier, results = threading.Barrier(len(clients)), [None] * len(clients)

    def work(i):
        barrier.wait()
        try:
            results[i] = clients[i].predict(observations[i])
        except Exception as err:  # kept for the assertions
            results[i] = err

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(clients))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    for c in clients:
        c.close()
    return results


def count_predict_batch_calls(monkeypatch) -> list[int]:
    """The batch size of every ``Act3DPolicy.predict_batch`` call from now on (the calls still run)."""
    calls = []
    original = Act3DPolicy.predict_batch

    def spy(self, batch, **kwargs):
        calls.append(len(batch))
        return original(self, batch, **kwargs)

    monkeypatch.setattr(Act3DPolicy, "predict_batch", spy)
    return calls


def test_concurrent_requests_run_as_one_batch_with_the_answers_they_get_alone(policy, monkeypatch):
    observations = [observation(), observation("open the top drawer", (0.3, 0.1, 0.2)),
                    observation("push the button", (0.5, -0.1, 0.25))]
    calls = count_predict_batch_calls(monkeypatch)
    alone = PolicyServer(policy, "127.0.0.1", 0, max_batch=1)
    srv, thread = running(alone)
    try:
        with PolicyClient(srv.url, timeout=30) as client:
            singles = [client.predict(o) for o in observations]
    finally:
        stop(srv, thread)
    assert calls == [1, 1, 1] and all(kp.info["batch_size"] == 1 for kp in singles)
    calls.clear()
    srv, thread = running(PolicyServer(policy, "127.0.0.1", 0, max_batch=8, batch_window_s=1.0))
    try:
        batched = _concurrently(srv.url, observations)
    finally:
        stop(srv, thread)
    assert calls == [3], calls  # one predict_batch for the three clients
    for single, kp in zip(singles, batched, strict=True):
        assert kp.info["batch_size"] == 3
        np.testing.assert_allclose(kp.position, single.position, atol=1e-6)
        np.testing.assert_allclose(kp.quat, single.quat, atol=1e-5)
        assert (kp.gripper_open, kp.ignore_collisions) == (single.gripper_open, single.ignore_collisions)


def test_a_request_the_model_refuses_fails_alone_and_the_rest_of_its_batch_is_answered(policy, monkeypatch):
    """No workspace check, so an all-invalid depth passes validation and the model refuses the batch."""
    calls = count_predict_batch_calls(monkeypatch)
    good = observation()
    blind = replace(good, cameras={n: replace(v, depth=np.zeros_like(v.depth)) for n, v in good.cameras.items()})
    as_served = wire.decode_observation(wire.unpack(wire.pack(wire.encode_observation(good))))  # depth in mm
    reference = policy.predict_batch([as_served], seeds=[policy.seed])[0]
    calls.clear()
    srv, thread = running(PolicyServer(policy, "127.0.0.1", 0, max_batch=8, batch_window_s=1.0))
    try:
        results = _concurrently(srv.url, [good, blind, good])
    finally:
        stop(srv, thread)
    assert calls == [3, 1, 1, 1], calls  # the batch, then one by one
    assert results[1].code == "bad_request" and "no valid depth" in results[1].message
    for kp in (results[0], results[2]):
        np.testing.assert_allclose(kp.position, reference.position, atol=1e-6)


def test_one_generator_per_batch_element_draws_what_each_draws_alone():
    lower, upper = torch.zeros(3), torch.ones(3)
    alone = [sample_in_ball(sample_in_box(1, 50, lower, upper, g)[:, 0], 40, 0.1, g)
             for g in (torch.Generator().manual_seed(s) for s in (3, 4))]
    gens = [torch.Generator().manual_seed(s) for s in (3, 4)]
    together = sample_in_ball(sample_in_box(2, 50, lower, upper, gens)[:, 0], 40, 0.1, gens)
    torch.testing.assert_close(together, torch.cat(alone), rtol=0, atol=0)
    with pytest.raises(InputError, match="generator: 2 generators for a batch of 3"):
        sample_in_box(3, 5, lower, upper, gens)


def test_batching_options_are_checked(policy):
    for bad, match in [({"max_batch": 0}, "max_batch"), ({"max_batch": 2.5}, "max_batch"),
                       ({"batch_window_s": -1}, "batch_window_s")]:
        with pytest.raises(ValueError, match=match):
            PolicyServer(policy, **bad)


# ----------------------------------------------------------------------------------------------
# The instruction feature cache
# ----------------------------------------------------------------------------------------------


class CountingEncoder(language.TextEncoder):
    """(len(text), 4) features; counts encodings."""

    dim = 4

    def __init__(self):
        super().__init__()
        self.encoded = 0

    def _encode_one(self, text):
        self.encoded += 1
        return torch.full((len(text), self.dim), float(len(text)))


def test_the_instruction_feature_cache_is_a_bounded_lru(monkeypatch):
    monkeypatch.setattr(language, "FEATURE_CACHE_BYTES", 10 * 100 * 4 * 4)  # ten 100-character instructions
    enc = CountingEncoder()
    texts = [f"{i:03d}" + "x" * 97 for i in range(30)]
    for t in texts[:10]:
        enc.encode([t])
    enc.encode([texts[0]])  # a hit: texts[0] becomes the most recently used
    assert enc.encoded == 10
    for t in texts[10:]:
        enc.encode([t])
    assert enc._cache_bytes <= language.FEATURE_CACHE_BYTES and len(enc._cache) == 10
    assert enc._cache_bytes == sum(f.nbytes for f in enc._cache.values())
    assert list(enc._cache) == texts[20:] and enc.encoded == 30
    tokens, mask = enc.encode([texts[0], "ab"])  # evicted: encoded again, still right
    assert enc.encoded == 32 and tokens.shape == (2, 100, 4) and mask[1].sum() == 2 and tokens[0, 0, 0] == 100


def test_concurrent_encodes_share_the_cache_safely():
    enc = CountingEncoder()
    texts = [f"instruction {i}" for i in range(20)]
    threads = [threading.Thread(target=lambda: [enc.encode([t]) for t in texts]) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert len(enc._cache) == 20 and enc._cache_bytes == sum(f.nbytes for f in enc._cache.values())
    assert enc.encoded <= 80
    encoded = enc.encoded
    enc.encode(texts)  # every text is cached now: nothing is encoded again
    assert enc.encoded == encoded

"""`asciivla serve`: the real `openai` client against a local server; bad requests get 4xx JSON errors."""

from __future__ import annotations

import json
import os
import socket
import threading
import time
import urllib.error
import urllib.request

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
pytest.importorskip("torch")
pytest.importorskip("fastapi")
pytest.importorskip("openai")

from test_policies_hf import observations, train_tiny  # noqa: E402
from test_train import cache, make_dataset  # noqa: E402,F401
from ties import assert_mostly_same_episodes, assert_same_answers, dtype  # noqa: E402

from asciivla.core import dsl, sim  # noqa: E402
from asciivla.core.scenes import generate_scene  # noqa: E402
from asciivla.policies import load_policy  # noqa: E402


class Server:
    """uvicorn on 127.0.0.1 in a thread, stopped at exit."""

    def __init__(self, app):
        import uvicorn

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        for _ in range(200):
            if self.server.started:
                return
            time.sleep(0.05)
        raise RuntimeError("server did not start")

    def stop(self):
        self.server.should_exit = True
        self.thread.join(timeout=10)


def serve(policy, **kw) -> Server:
    from asciivla.apps.serve import make_app

    return Server(make_app(policy, "asciivla-test", **kw))


@pytest.fixture(scope="module")
def served(cache, tmp_path_factory):
    d = tmp_path_factory.mktemp("s")
    train_tiny(d / "run", make_dataset(d / "data"))
    policy = load_policy(f"hf:{d / 'run'}")
    srv = serve(policy, max_request_bytes=200_000)
    yield policy, srv
    srv.stop()


def post(url: str, data: bytes, headers=None) -> tuple[int, dict]:
    req = urllib.request.Request(url + "/v1/chat/completions", data=data, method="POST",
                                 headers={"Content-Type": "application/json", **(headers or {})})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_openai_client_matches_in_process_policy(served):
    import openai

    policy, srv = served
    client = openai.OpenAI(base_url=srv.url + "/v1", api_key="EMPTY", max_retries=0, timeout=30)
    assert [m.id for m in client.models.list().data] == ["asciivla-test"]
    obs = observations(4)
    r = client.chat.completions.create(model="asciivla-test", messages=policy.messages(obs[0]), temperature=0,
                                       max_tokens=12)
    # exact in fp32; in bf16 the server's batch make-up (its 5 ms window) may part an answer at a near-tie
    assert_same_answers(policy, obs[:1], [r.choices[0].message.content], policy.act([obs[0]]))
    assert r.usage.prompt_tokens > 300 and 1 <= r.usage.completion_tokens <= 12
    remote = load_policy(f"openai:{srv.url}")  # concurrent requests: the server batches them
    assert remote.model == "asciivla-test"
    assert_same_answers(policy, obs, remote.act(obs), policy.act(obs))


@pytest.mark.parametrize("body,status", [
    (b"{not json", 400),
    (b"[1, 2]", 400),
    (json.dumps({"model": "m"}).encode(), 400),
    (json.dumps({"messages": [{"role": "robot", "content": "x"}]}).encode(), 400),
    (json.dumps({"messages": [{"role": "user", "content": 5}]}).encode(), 400),
    (json.dumps({"messages": [{"role": "user", "content": "x"}], "n": 3}).encode(), 400),
    (json.dumps({"messages": [{"role": "user", "content": "x"}], "stream": True}).encode(), 400),
    (json.dumps({"messages": [{"role": "user", "content": "x"}], "max_tokens": 100000}).encode(), 400),
    (json.dumps({"messages": [{"role": "user", "content": [{"type": "image_url", "image_url": {"url": "data:,"}}]}]}).encode(), 400),
    (json.dumps({"messages": [{"role": "user", "content": "x" * 300_000}]}).encode(), 413),
    (json.dumps({"messages": [{"role": "user", "content": "Instruction:  \nGripper: 3,4"}]}).encode(), 400),
    (json.dumps({"messages": [{"role": "user", "content": "Instruction: " + "go " * 300 + "\nGripper: 3,4"}]}).encode(), 400),
])
def test_bad_requests_get_json_4xx(served, body, status):
    _, srv = served
    code, payload = post(srv.url, body)
    assert code == status
    assert payload["error"]["type"] == "invalid_request_error" and payload["error"]["message"]
    # ... and the server still answers.
    code, ok = post(srv.url, json.dumps({"messages": [{"role": "user", "content": "hi"}], "max_tokens": 3}).encode())
    assert code == 200 and isinstance(ok["choices"][0]["message"]["content"], str)


def test_openai_policy_survives_malformed_replies(cache):
    """A reply that is not an action comes back raw (the env records it invalid)."""
    # An untrained model writes garbage (torn UTF-8, newlines, nothing at all); fp32: the same on every CPU.
    policy = load_policy("hf:tiny-qwen3", dtype="fp32")
    srv = serve(policy)
    try:
        obs = observations(4)
        out = load_policy(f"openai:{srv.url}", max_tokens=2).act(obs)
        want = [text for text, _, _ in policy.generate([policy.messages(o) for o in obs], max_new_tokens=2)]
        assert out == want  # each reply as the model wrote it
    finally:
        srv.stop()
    scene = generate_scene(0, "simple")
    for a in out:
        st, res = sim.step(scene, sim.initial_state(scene), a)
        assert dsl.try_parse(a)[0] is None and res.action is None and res.error and st.outcome is sim.Outcome.INVALID, a


def test_unreachable_endpoint_raises_after_retries():
    import openai

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    pol = load_policy(f"openai:http://127.0.0.1:{port}", model="m", timeout=1, max_retries=1)
    with pytest.raises(openai.APIConnectionError):
        pol.act(observations(1))


def test_openai_policy_refuses_a_misspelt_option():
    """A keyword the endpoint policy does not know is an error, not silently dropped."""
    with pytest.raises(TypeError, match="max_token"):
        load_policy("openai:http://127.0.0.1:9", max_token=2)


def test_serve_cli_help(capsys):
    from asciivla.apps.serve import cli_main

    with pytest.raises(SystemExit):
        cli_main(["--help"])
    assert "--max-batch" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.smollm2
def test_smollm2_served_equals_in_process():
    policy = load_policy("hf:smollm2-135m")
    srv = serve(policy)
    try:
        obs = observations(2)
        assert_same_answers(policy, obs, load_policy(f"openai:{srv.url}").act(obs), policy.act(obs))
    finally:
        srv.stop()


def test_vision_policy_served(cache, tmp_path):
    """A --vision run behind the server: the frame travels as a PNG data URL, the actions match."""
    data = make_dataset(tmp_path / "vdata", seeds=(0,), regimes=("simple",), rgb=True, max_steps=2)
    train_tiny(tmp_path / "vrun", data, steps=1, model="tiny-qwen2-vl", vision=True)
    policy = load_policy(f"hf:{tmp_path / 'vrun'}", dtype="fp32")  # fp32: any batch make-up, the same answers
    assert str(dtype(policy)) == "torch.float32"
    srv = serve(policy)
    try:
        obs = observations(3, rgb=True)
        remote = load_policy(f"openai:{srv.url}", vision=True)
        assert remote.wants_rgb and remote.act(obs) == policy.act(obs)
        code, payload = post(srv.url, json.dumps({"messages": [{"role": "user", "content": "no image"}]}).encode())
        assert code == 400 and "image" in payload["error"]["message"]
    finally:
        srv.stop()


@pytest.mark.slow
@pytest.mark.smollm2
def test_the_shipped_default_served_gives_the_in_process_episodes(tmp_path):
    """What a user of `asciivla serve` gets: the shipped default behind the server, driven by `asciivla
    eval --policy openai:URL` (profile and history from the server's /v1/models card), ends the same
    episodes as `asciivla eval --policy default` on the same seeds (bf16 kernels may batch differently,
    so at least 90 % of them, not all)."""
    from asciivla import cli
    from asciivla.policies.shipped import default_policy

    spec, why = default_policy()
    assert why is None, why  # this checkout ships a controller that is the default
    srv = serve(load_policy(spec))
    try:
        common = ["--episodes-per-regime", "2", "--split", "val", "--batch-size", "10"]
        assert cli.main(["eval", "--policy", f"openai:{srv.url}", *common, "--out", str(tmp_path / "served")]) == 0
    finally:
        srv.stop()
    assert cli.main(["eval", "--policy", "default", *common, "--out", str(tmp_path / "local")]) == 0

    assert_mostly_same_episodes(tmp_path / "served", tmp_path / "local", 10, 9)

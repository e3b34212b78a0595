"""`openai:URL` against a fake OpenAI server (stdlib `http.server` in a thread): what each request carries.

The fake lists the models it is given (with any extra card fields) and answers every chat completion
with one fixed DSL action, recording the request bodies.
"""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

pytest.importorskip("openai")

from asciivla import cli  # noqa: E402
from asciivla.acting.observation import prompt  # noqa: E402
from asciivla.acting.prompts import READS  # noqa: E402
from asciivla.acting.rollout import run_episodes  # noqa: E402
from asciivla.evaluation.evaluate import episode_specs  # noqa: E402
from asciivla.policies import load_policy  # noqa: E402

ACTION = "GRIP(PICK)"
STOP = "UNREACHABLE(BLOCKED)"  # ends an episode at its first step


class FakeOpenAI:
    """`GET /v1/models` lists `models`; `POST /v1/chat/completions` records the body and answers ACTION."""

    def __init__(self, models: list[dict]):
        self.models, self.requests = models, []
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def _send(self, status: int, payload: dict) -> None:
                data = json.dumps(payload).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def do_GET(self):  # noqa: N802 - http.server's naming
                if self.path.rstrip("/") == "/v1/models":
                    return self._send(200, {"object": "list", "data": [
                        {"object": "model", "created": 0, "owned_by": "fake", **m} for m in fake.models]})
                self._send(404, {"error": {"message": "not found"}})

            def do_POST(self):  # noqa: N802
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                fake.requests.append(body)
                self._send(200, {"id": "chatcmpl-0", "object": "chat.completion", "created": 0, "model": body["model"],
                                 "choices": [{"index": 0, "finish_reason": "stop",
                                              "message": {"role": "assistant", "content": ACTION}}]})

            def log_message(self, *args):  # quiet
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def fake(request):
    srv = FakeOpenAI(request.param)
    yield srv
    srv.close()


TWO = [{"id": "base"}, {"id": "asciivla"}]
CARD = [{"id": "asciivla", "profile": "slots-facts", "history": "actions"}]
SPECS = dict(split="test", per_regime=1, regimes=("simple",))


def rollout_observations(action: str) -> list:
    """The observations of the episode the tests run, rolled out in process answering `action` always."""
    seen = []

    class Recorder:
        name = "recorder"

        def act(self, batch):
            seen.extend(batch)
            return [action] * len(batch)

    run_episodes(Recorder(), episode_specs(**SPECS))
    return seen


def run_eval(url: str, tmp_path, *flags: str) -> int:
    return cli.main(["eval", "--policy", f"openai:{url}", "--episodes-per-regime", "1", "--regimes", "simple",
                     "--out", str(tmp_path / "ev"), *flags])


@pytest.mark.parametrize("fake", [TWO], indirect=True)
def test_several_models_need_model(fake, tmp_path, capsys):
    assert run_eval(fake.url, tmp_path) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--model" in err and "base" in err and "asciivla" in err, err
    assert fake.requests == []  # refused before any episode ran


@pytest.mark.parametrize("fake", [TWO], indirect=True)
def test_every_request_carries_model_thinking_off_and_the_profile(fake, tmp_path):
    assert run_eval(fake.url, tmp_path, "--model", "asciivla", "--profile", "slots-facts") == 0
    want = [prompt(ob, "actions", "slots-facts") for ob in rollout_observations(ACTION)]
    assert fake.requests and len(fake.requests) == len(want)
    for body in fake.requests:
        assert body["model"] == "asciivla"
        assert body["chat_template_kwargs"]["enable_thinking"] is False
        assert body["temperature"] == 0
    # one episode: one request per step, in step order
    assert [body["messages"] for body in fake.requests] == want
    assert json.loads((tmp_path / "ev" / "metrics.json").read_text())["reads"] == READS["slots-facts"]


@pytest.mark.parametrize("fake", [TWO], indirect=True)
def test_no_thinking_off_sends_no_chat_template_kwargs(fake):
    policy = load_policy(f"openai:{fake.url}", model="base", thinking_off=False)
    ob = rollout_observations(STOP)[0]
    assert policy.act([ob]) == [ACTION]
    assert "chat_template_kwargs" not in fake.requests[0]
    assert fake.requests[0]["messages"] == prompt(ob, "actions", "paper")


@pytest.mark.parametrize("fake", [CARD], indirect=True)
def test_the_served_card_gives_profile_and_history(fake):
    policy = load_policy(f"openai:{fake.url}")
    policy.check_endpoint()
    assert (policy.model, policy.profile, policy.history) == ("asciivla", "slots-facts", "actions")
    ob = rollout_observations(STOP)[0]
    policy.act([ob])
    assert fake.requests[0]["messages"] == prompt(ob, "actions", "slots-facts")


@pytest.mark.parametrize("fake", [CARD], indirect=True)
@pytest.mark.parametrize("flags,named", [(["--profile", "paper"], "--profile paper"),
                                         (["--history", "none"], "--history none"),
                                         (["--model", "other"], "--model other")])
def test_a_flag_the_card_contradicts_is_refused(fake, flags, named, tmp_path, capsys):
    assert run_eval(fake.url, tmp_path, *flags) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err, err
    assert fake.requests == []


@pytest.mark.parametrize("flags,named", [(["--policy", "teacher", "--profile", "slots-facts"], "--profile"),
                                         (["--profile", "bogus"], "--profile bogus"),
                                         (["--history", "frames:x"], "--history frames:x"),
                                         (["--concurrency", "0"], "--concurrency 0")])
def test_bad_openai_flags_exit_2(flags, named, capsys):
    argv = ["eval", "--policy", "openai:http://127.0.0.1:9", "--episodes-per-regime", "1"]
    assert cli.main(argv + flags) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err, err


def test_serve_lists_its_profile_and_history():
    """`asciivla serve`'s /v1/models card: what the client reads (a stand-in policy, no model loaded)."""
    pytest.importorskip("fastapi")
    pytest.importorskip("httpx")
    from types import SimpleNamespace

    from fastapi.testclient import TestClient

    from asciivla.apps.serve import make_app

    stub = SimpleNamespace(profile="slots-facts", history="actions", vision=False, max_new_tokens=12)
    card = TestClient(make_app(stub, "asciivla")).get("/v1/models").json()["data"]
    assert card == [{"id": "asciivla", "object": "model", "created": 0, "owned_by": "asciivla",
                     "profile": "slots-facts", "history": "actions", "notes": False}]


@pytest.mark.parametrize("fake, budget", [([{**CARD[0], "notes": True}], 24), ([{**CARD[0], "notes": False}], 12),
                                          (CARD, 24)], indirect=["fake"])
def test_the_budget_holds_a_note_unless_the_card_says_the_model_writes_none(fake, budget):
    policy = load_policy(f"openai:{fake.url}")
    policy.act([rollout_observations(STOP)[0]])
    assert fake.requests[0]["max_tokens"] == budget
    given = load_policy(f"openai:{fake.url}", max_tokens=7)
    given.act([rollout_observations(STOP)[0]])
    assert fake.requests[1]["max_tokens"] == 7

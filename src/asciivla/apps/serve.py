"""`asciivla serve --policy hf:RUN --port 8000`: a controller behind OpenAI's `/v1/chat/completions`.

Any OpenAI-compatible client (the `openai` package, `asciivla eval --policy openai:URL`, a robot-side
script) sends the chat of `prompts.messages` and gets one action back. Requests that arrive together
are decoded together: a collector thread gathers up to `--max-batch` of them within `--batch-wait-ms`
and runs one batched greedy `generate`. Decoding is always greedy (temperature and top_p are ignored)
so the served controller gives the same actions as `hf:RUN` in process. `/v1/models` lists the model
with the prompt `profile` and `history` it was trained with, which `openai:URL` clients then use.

Malformed, unsupported or oversized requests get a 4xx with an OpenAI-style JSON error body; no request
can take the server down. For GPU serving at scale use vLLM instead (docs/serving.md).
"""


import base64
import io
import json
import queue
import threading
import time
import uuid
from concurrent.futures import Future
from dataclasses import dataclass

from ..core.cli_args import parse_args

ROLES = ("system", "user", "assistant")


@dataclass
class ServeConfig:
    """Serve a policy as an OpenAI-compatible chat endpoint."""

    policy: str
    """hf:RUN_OR_PATH (an asciivla train run, a model path or a short name such as hf:smollm2-135m)"""
    host: str = "127.0.0.1"
    """interface to bind (0.0.0.0 to expose it on the network)"""
    port: int = 8000
    """TCP port"""
    model_name: str | None = None
    """model id reported by /v1/models and in responses (default: the policy spec)"""
    max_batch: int = 16
    """most requests decoded together"""
    batch_wait_ms: float = 5.0
    """how long the first request of a batch waits for company"""
    max_request_bytes: int = 1_000_000
    """larger request bodies get 413"""
    max_tokens_cap: int = 64
    """largest max_tokens a request may ask for"""
    constrained: bool = False
    """grammar-constrained decoding (every reply is a valid DSL action)"""


class RequestError(Exception):
    def __init__(self, status: int, message: str, param: str | None = None):
        super().__init__(message)
        self.status, self.message, self.param = status, message, param


def _decode_image(url: str):
    from PIL import Image

    if not url.startswith("data:image/") or ";base64," not in url:
        raise RequestError(400, "image_url must be a base64 data URL (data:image/png;base64,...)", "messages")
    try:
        return Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1], validate=True))).convert("RGB")
    except Exception as e:  # noqa: BLE001 - any undecodable image is the client's error
        raise RequestError(400, f"could not decode the image: {type(e).__name__}", "messages") from None


def parse_request(body: dict, vision: bool, cap: int, default_tokens: int) -> tuple[list[dict], list, int]:
    """Validate a chat-completions body; returns (chat messages, images, max_tokens)."""
    if not isinstance(body, dict):
        raise RequestError(400, "the request body must be a JSON object")
    if body.get("stream"):
        raise RequestError(400, "stream=true is not supported", "stream")
    if body.get("n", 1) != 1:
        raise RequestError(400, "only n=1 is supported", "n")
    msgs = body.get("messages")
    if not isinstance(msgs, list) or not msgs:
        raise RequestError(400, "messages must be a non-empty list", "messages")
    if len(msgs) > 64:
        raise RequestError(400, "at most 64 messages", "messages")
    chat, images = [], []
    for m in msgs:
        if not isinstance(m, dict) or m.get("role") not in ROLES:
            raise RequestError(400, f"each message needs a role in {ROLES}", "messages")
        content = m.get("content")
        if isinstance(content, str):
            chat.append({"role": m["role"], "content": content})
            continue
        if not isinstance(content, list):
            raise RequestError(400, "message content must be a string or a list of parts", "messages")
        parts = []
        for p in content:
            kind = p.get("type") if isinstance(p, dict) else None
            if kind == "text" and isinstance(p.get("text"), str):
                parts.append({"type": "text", "text": p["text"]})
            elif kind == "image_url" and isinstance(p.get("image_url"), dict) and isinstance(p["image_url"].get("url"), str):
                if not vision:
                    raise RequestError(400, "this model takes no images", "messages")
                images.append(_decode_image(p["image_url"]["url"]))
                parts.append({"type": "image"})
            else:
                raise RequestError(400, "content parts must be {type: text, text} or {type: image_url, image_url: {url}}",
                                   "messages")
        # Text-only chat templates want strings.
        chat.append({"role": m["role"], "content": parts if vision else "".join(p["text"] for p in parts)})
    if vision and len(images) != 1:
        raise RequestError(400, "a vision request carries exactly one image", "messages")
    _check_instruction_line(chat)
    n = body.get("max_completion_tokens", body.get("max_tokens", default_tokens))
    if n is None:
        n = default_tokens
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= cap:
        raise RequestError(400, f"max_tokens must be an integer in 1..{cap}", "max_tokens")
    return chat, images, n


def _check_instruction_line(chat: list[dict]) -> None:
    """A controller prompt's `Instruction:` line (the last user turn's, as `prompts.user_message` writes
    it) must hold an instruction the controller takes (`wording.check_instruction`): 400 otherwise. A
    chat with no such line is not a controller prompt and is not checked."""
    from ..core.errors import InputError
    from ..core.wording import check_instruction

    users = [m["content"] for m in chat if m["role"] == "user"]
    text = users[-1] if users else ""
    if not isinstance(text, str):
        text = "".join(p.get("text", "") for p in text if p.get("type") == "text")
    for line in text.split("\n"):
        if line.startswith("Instruction:"):
            try:
                check_instruction(line[len("Instruction:"):])
            except InputError as e:
                raise RequestError(400, str(e), "messages") from None
            return


class Batcher:
    """Collects concurrent requests into batched `policy.generate` calls on one worker thread."""

    def __init__(self, policy, max_batch: int, wait_s: float):
        self.policy, self.max_batch, self.wait_s = policy, max_batch, wait_s
        self.q: queue.Queue = queue.Queue()
        threading.Thread(target=self._loop, daemon=True, name="asciivla-batcher").start()

    def submit(self, chat: list[dict], images: list, max_tokens: int) -> Future:
        fut: Future = Future()
        self.q.put((chat, images, max_tokens, fut))
        return fut

    def _loop(self) -> None:
        while True:
            batch = [self.q.get()]
            deadline = time.monotonic() + self.wait_s
            while len(batch) < self.max_batch:
                try:
                    batch.append(self.q.get(timeout=max(0.0, deadline - time.monotonic())))
                except queue.Empty:
                    break
            # One generate per max_tokens value, so a long budget never changes a short one's reply.
            for n in sorted({b[2] for b in batch}):
                group = [b for b in batch if b[2] == n]
                try:
                    images = [b[1][0] for b in group] if self.policy.vision else None
                    outs = self.policy.generate([b[0] for b in group], images, max_new_tokens=n)
                    for b, o in zip(group, outs):
                        b[3].set_result(o)
                except Exception as e:  # noqa: BLE001 - reported to each waiting request as a 500
                    for b in group:
                        b[3].set_exception(e)


def make_app(policy, model_name: str, max_batch: int = 16, batch_wait_ms: float = 5.0,
             max_request_bytes: int = 1_000_000, max_tokens_cap: int = 64):
    """The FastAPI app: POST /v1/chat/completions, GET /v1/models, GET /health."""
    import asyncio

    from fastapi import FastAPI, Request
    from fastapi.responses import JSONResponse

    app = FastAPI(title="asciivla controller")
    batcher = Batcher(policy, max_batch, batch_wait_ms / 1000)

    def error(status: int, message: str, param: str | None = None) -> JSONResponse:
        kind = "invalid_request_error" if status < 500 else "server_error"
        return JSONResponse({"error": {"message": message, "type": kind, "param": param, "code": status}}, status)

    @app.exception_handler(Exception)
    async def _unexpected(request, exc):  # a bug in a request path answers 500, the server stays up
        return error(500, f"internal error: {type(exc).__name__}")

    @app.get("/health")
    async def health():
        return {"status": "ok"}

    @app.get("/v1/models")
    async def list_models():
        # the prompt the model was trained on, beside OpenAI's fields: `openai:URL` clients build it from these
        return {"object": "list", "data": [{"id": model_name, "object": "model", "created": 0, "owned_by": "asciivla",
                                            "profile": policy.profile, "history": policy.history,
                                            "notes": bool(getattr(policy, "notes", False))}]}

    @app.post("/v1/chat/completions")
    async def chat_completions(request: Request):
        declared = request.headers.get("content-length")
        if declared is not None and declared.isdigit() and int(declared) > max_request_bytes:
            return error(413, f"request body over {max_request_bytes} bytes")
        raw = bytearray()
        async for chunk in request.stream():
            raw += chunk
            if len(raw) > max_request_bytes:
                return error(413, f"request body over {max_request_bytes} bytes")
        try:
            body = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError):
            return error(400, "the request body is not valid JSON")
        try:
            chat, images, n = parse_request(body, policy.vision, max_tokens_cap, policy.max_new_tokens)
        except RequestError as e:
            return error(e.status, e.message, e.param)
        try:
            text, prompt_tokens, completion_tokens = await asyncio.wrap_future(batcher.submit(chat, images, n))
        except Exception as e:  # noqa: BLE001
            return error(500, f"generation failed: {type(e).__name__}: {e}"[:500])
        return {
            "id": f"chatcmpl-{uuid.uuid4().hex}", "object": "chat.completion", "created": int(time.time()),
            "model": model_name,
            "choices": [{"index": 0, "message": {"role": "assistant", "content": text},
                         "finish_reason": "stop" if completion_tokens < n else "length", "logprobs": None}],
            "usage": {"prompt_tokens": prompt_tokens, "completion_tokens": completion_tokens,
                      "total_tokens": prompt_tokens + completion_tokens},
        }

    return app


def build(cfg: ServeConfig):
    """Load the policy and build its app."""
    if not cfg.policy.startswith("hf:"):
        raise SystemExit("asciivla serve: --policy must be hf:RUN_OR_PATH (teacher and random need the privileged state)")
    from ..policies.hf import HFPolicy

    policy = HFPolicy(cfg.policy[3:], constrained=cfg.constrained)
    app = make_app(policy, cfg.model_name or cfg.policy, cfg.max_batch, cfg.batch_wait_ms, cfg.max_request_bytes,
                   cfg.max_tokens_cap)
    app.state.capability = policy.capability
    return app


def cli_main(argv: list[str]) -> int:
    import uvicorn

    cfg = parse_args(ServeConfig, argv, "serve")
    app = build(cfg)
    print(f"serving {cfg.policy} at http://{cfg.host}:{cfg.port}/v1/chat/completions")
    print(f"on this machine: {app.state.capability.line()}")
    uvicorn.run(app, host=cfg.host, port=cfg.port, log_level="info")
    return 0

"""`openai:URL`: any OpenAI-compatible chat endpoint as a batched policy.

Works with `asciivla serve`, vLLM's and llama.cpp's servers and hosted APIs. The batch is sent as
concurrent requests (greedy: temperature 0), each with a timeout and the client's retries with
backoff. A reply whose text is not an action is returned as is (the simulator records it invalid);
an endpoint that stays unreachable after the retries raises, since that is a broken run, not a
policy failure.
"""

from __future__ import annotations

import base64
import io
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Sequence
from urllib.parse import urlparse

from ..acting import prompts
from ..acting.observation import Observation, prompt
from ..core.errors import InputError


def base_url(url: str) -> str:
    """`http://host:8000` -> `http://host:8000/v1`; a URL with a path is kept as given."""
    url = url.rstrip("/")
    return url + "/v1" if urlparse(url).path in ("", "/") else url


def png_data_url(rgb) -> str:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


class OpenAIPolicy:
    """Args:
        url: server URL (`http://127.0.0.1:8000` or `.../v1`).
        model: model name to send (default: the first one the server lists).
        api_key: default `$OPENAI_API_KEY`, else "EMPTY" (local servers ignore it).
        timeout: seconds per request; max_retries: retries on connection errors, 408/409/429/5xx.
        max_tokens: completion budget per action.
        history: prompt history mode (must match what the model was trained with).
        vision: send the 96x54 frame as an image part instead of the ASCII raster.
        concurrency: requests in flight at once.
        profile: prompt profile the served model was fine-tuned with (paper | compact | sparse).
    """

    def __init__(self, url: str, *, model: str | None = None, api_key: str | None = None, timeout: float = 60.0,
                 max_retries: int = 3, max_tokens: int = 12, history: str = prompts.DEFAULT_HISTORY,
                 vision: bool = False, concurrency: int = 16, profile: str = prompts.DEFAULT_PROFILE):
        import openai

        self.name = f"openai:{url}"
        self.client = openai.OpenAI(base_url=base_url(url), api_key=api_key or os.environ.get("OPENAI_API_KEY") or "EMPTY",
                                    timeout=timeout, max_retries=max_retries)
        self._model = model
        self.max_tokens, self.history, self.vision = max_tokens, history, vision
        self.wants_rgb = vision
        prompts.HistorySpec.parse(history)
        self.profile = prompts.check_profile(profile)
        self.pool = ThreadPoolExecutor(max_workers=concurrency)

    def check_endpoint(self, timeout: float = 5.0) -> None:
        """Fail fast, with one try and a short timeout, when no server answers at the URL (before a run,
        rather than after the first batch's retries). Resolves the model name on the way when unset."""
        import openai

        try:
            listed = self.client.with_options(max_retries=0, timeout=timeout).models.list()
        except openai.APIConnectionError as e:  # refused, unresolvable or timed out
            raise InputError(f"{self.name}: no server answers at {self.client.base_url} ({e})") from e
        except openai.APIStatusError:
            return  # it answers, only not /models: fine when the model name is given
        if self._model is None and listed.data:
            self._model = listed.data[0].id

    @property
    def model(self) -> str:
        if self._model is None:
            self._model = self.client.models.list().data[0].id
        return self._model

    def messages(self, ob: Observation) -> list[dict]:
        out = prompt(ob, self.history, self.profile, vision=self.vision)
        if not self.vision:
            return out
        if ob.rgb is None:
            raise ValueError("a vision policy needs Observation.rgb (roll out with want_rgb=True)")
        for m in out:
            if isinstance(m["content"], list):
                m["content"] = [{"type": "image_url", "image_url": {"url": png_data_url(ob.rgb)}} if p["type"] == "image"
                                else p for p in m["content"]]
        return out

    def complete(self, messages: list[dict]) -> str:
        """One greedy chat completion's text ("" when the server returns no content)."""
        import openai

        try:
            r = self.client.chat.completions.create(model=self.model, messages=messages, temperature=0,
                                                    max_tokens=self.max_tokens)
        except (openai.BadRequestError, openai.UnprocessableEntityError) as e:
            # The server refused this prompt (e.g. too long for its context): a failed step, not a crash.
            return f"<error: {type(e).__name__}>"
        if not r.choices:
            return ""
        return (r.choices[0].message.content or "").strip()

    def act(self, batch: Sequence[Observation]) -> list[str]:
        model = self.model  # resolve once, before the threads
        del model
        return list(self.pool.map(self.complete, [self.messages(ob) for ob in batch]))

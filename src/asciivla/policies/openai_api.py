"""`openai:URL`: any OpenAI-compatible chat endpoint as a batched policy.

Works with `asciivla serve`, vLLM's and llama.cpp's servers and hosted APIs. The batch is sent as
concurrent requests (greedy: temperature 0), each with a timeout and the client's retries with
backoff, and each with `chat_template_kwargs: {"enable_thinking": false}`, as training rendered the chat
template (Qwen3 would otherwise think before answering).

The model, prompt profile and history come from the flags where given, else from the server's
`/v1/models` card (`asciivla serve` lists its adapter's `profile` and `history` on its model object):
a server listing several models needs the model named, and a given profile or history that the card
contradicts is refused, since the served model would read a prompt it was never trained on.

A reply whose text is not an action is returned as is (the simulator records it invalid); an endpoint
that stays unreachable after the retries raises, since that is a broken run, not a policy failure.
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
from ..core.errors import InputError, require


def base_url(url: str) -> str:
    """`http://host:8000` -> `http://host:8000/v1`; a URL with a path is kept as given."""
    url = url.rstrip("/")
    return url + "/v1" if urlparse(url).path in ("", "/") else url


def png_data_url(rgb) -> str:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def check_options(policy: str, model: str | None, profile: str | None, history: str | None,
                  concurrency: int = 16) -> None:
    """A command's `openai:` options checked before any server is asked (InputError naming the flag);
    `--model`, `--profile` and `--history` are refused with other policies (an `hf:` run reads its
    own meta.json)."""
    given = [f for f, v in (("--model", model), ("--profile", profile), ("--history", history)) if v is not None]
    require(not given or policy.startswith("openai:"),
            f"{' '.join(given)} with --policy {policy}: only for an openai:URL policy")
    require(profile is None or profile in prompts.PROFILES,
            f"--profile {profile}: choose one of {', '.join(prompts.PROFILES)}")
    if history is not None:
        try:
            prompts.HistorySpec.parse(history)
        except ValueError as e:
            raise InputError(f"--history {history}: {e}") from None
    require(concurrency >= 1, f"--concurrency {concurrency}: must be at least 1")


ACTION_TOKENS = 12  # the completion budget of one action (the HF policy's own default)


class OpenAIPolicy:
    """Args:
        url: server URL (`http://127.0.0.1:8000` or `.../v1`).
        model: model name to send; default: the one model the server lists (several: an error).
        api_key: default `$OPENAI_API_KEY`, else "EMPTY" (local servers ignore it).
        timeout: seconds per request; max_retries: retries on connection errors, 408/409/429/5xx.
        max_tokens: completion budget per action; default 12 (the longest action is 10 SmolLM2 tokens), and
            12 more (`core.notes.NOTE_TOKENS`) where the server's card says the model writes a note first or
            the server has no card to say (vLLM, llama.cpp: a model that writes none stops earlier).
        history: prompt history mode the served model was trained with; default: the server's card,
            else "actions".
        vision: send the 96x54 frame as an image part instead of the ASCII raster.
        concurrency: requests in flight at once.
        profile: prompt profile the served model was fine-tuned with (`prompts.PROFILES`); default: the
            server's card, else paper.
        thinking_off: send `chat_template_kwargs: {"enable_thinking": false}` with every request (False:
            send no chat_template_kwargs, for servers that refuse the field).
    """

    def __init__(self, url: str, *, model: str | None = None, api_key: str | None = None, timeout: float = 60.0,
                 max_retries: int = 3, max_tokens: int | None = None, history: str | None = None, vision: bool = False,
                 concurrency: int = 16, profile: str | None = None, thinking_off: bool = True):
        import openai

        self.name = f"openai:{url}"
        self.client = openai.OpenAI(base_url=base_url(url), api_key=api_key or os.environ.get("OPENAI_API_KEY") or "EMPTY",
                                    timeout=timeout, max_retries=max_retries)
        self._model = model
        self.max_tokens, self.vision = max_tokens, vision
        self.wants_rgb = vision
        # what the user gave; the card of the served model fills in the rest (`resolve`)
        self._given = {"profile": profile, "history": history}
        self.history = str(prompts.HistorySpec.parse(history or prompts.DEFAULT_HISTORY))
        self.profile = prompts.check_profile(profile or prompts.DEFAULT_PROFILE)
        self.extra_body = {"chat_template_kwargs": {"enable_thinking": False}} if thinking_off else None
        self.pool = ThreadPoolExecutor(max_workers=concurrency)
        self._resolved = False

    def check_endpoint(self, timeout: float = 5.0) -> None:
        """Fail fast, with one try and a short timeout, when no server answers at the URL (before a run,
        rather than after the first batch's retries); then `resolve` the model, profile and history."""
        import openai

        try:
            listed = self.client.with_options(max_retries=0, timeout=timeout).models.list()
        except openai.APIConnectionError as e:  # refused, unresolvable or timed out
            raise InputError(f"{self.name}: no server answers at {self.client.base_url} ({e})") from e
        except openai.APIStatusError:
            listed = None  # it answers, only not /models: fine when the model name is given
        self.resolve({m.id: m for m in listed.data} if listed is not None else {})

    def resolve(self, cards: dict | None = None) -> None:
        """Settle the model name, profile and history from the flags and the server's `/v1/models` list
        (`cards`: model objects by id, fetched here when None; {} where the server has no list). Raises
        InputError where the server lists several models and none was named, the named one is not
        listed, or its card contradicts a given profile or history."""
        import openai

        if self._resolved:
            return
        if cards is None:
            try:
                cards = {m.id: m for m in self.client.models.list().data}
            except openai.APIStatusError:
                cards = {}
        if self._model is None:
            if len(cards) != 1:
                names = ", ".join(cards) or "none"
                raise InputError(f"{self.name}: the server lists {len(cards)} models ({names}): "
                                 "choose one with --model")
            self._model = next(iter(cards))
        elif cards and self._model not in cards:
            raise InputError(f"--model {self._model}: not among the models {self.name} lists ({', '.join(cards)})")
        card = cards.get(self._model)
        for key, default in (("profile", prompts.DEFAULT_PROFILE), ("history", prompts.DEFAULT_HISTORY)):
            served, given = getattr(card, key, None), self._given[key]
            if given is not None and served is not None and str(served) != given:
                raise InputError(f"--{key} {given}: the server's model {self._model} was trained with {key} {served} "
                                 f"(its /v1/models card); drop --{key} or give --{key} {served}")
            value = str(given or served or default)
            try:
                if key == "profile":
                    self.profile = prompts.check_profile(value)
                else:
                    self.history = str(prompts.HistorySpec.parse(value))
            except ValueError as e:  # a card from a newer asciivla, say
                raise InputError(f"{self.name}: model {self._model}: {e}") from None
        if self.max_tokens is None:
            from ..core.notes import NOTE_TOKENS

            notes = getattr(card, "notes", None)
            self.max_tokens = ACTION_TOKENS + (0 if notes is False else NOTE_TOKENS)
        self._resolved = True

    @property
    def model(self) -> str:
        self.resolve()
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

        model = self.model  # resolved first: the card settles the budget too
        try:
            r = self.client.chat.completions.create(model=model, messages=messages, temperature=0,
                                                    max_tokens=self.max_tokens, extra_body=self.extra_body)
        except (openai.BadRequestError, openai.UnprocessableEntityError) as e:
            # The server refused this prompt (e.g. too long for its context): a failed step, not a crash.
            return f"<error: {type(e).__name__}>"
        if not r.choices:
            return ""
        return (r.choices[0].message.content or "").strip()

    def act(self, batch: Sequence[Observation]) -> list[str]:
        self.resolve()  # once, before the threads: the prompts depend on the served card
        return list(self.pool.map(self.complete, [self.messages(ob) for ob in batch]))

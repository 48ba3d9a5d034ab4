"""Task-relevant entities from a natural-language instruction (the paper's LLM step), pluggable.

- `VocabularyExtractor` (offline default): matches the instruction against the env's object vocabulary
  (names, synonyms, plural forms, multi-word phrases).
- `LLMExtractor`: sends the paper's prompt to any OpenAI-compatible ``/chat/completions`` endpoint; answers are
  cached on disk (keyed by endpoint, model and prompt) so runs are reproducible and offline after the first.

An extractor returns entity words; `resolve_entities` maps them onto the env's objects through the vocabulary.
"""

from __future__ import annotations

import hashlib
import json
import re
import urllib.error
import urllib.request
from pathlib import Path
from typing import Protocol

from sg_bench.errors import ConfigError

PAPER_PROMPT = 'Imagine you are a robot performing the task "{task}", what are the task-relevant objects?'
ANSWER_FORMAT = " Answer with a JSON list of short lower-case object names only, e.g. [\"cup\", \"microwave\"]."


class EntityExtractor(Protocol):
    def extract(self, instruction: str, vocabulary: dict[str, tuple[str, ...]]) -> list[str]:
        """Entity words for `instruction` (the vocabulary is a hint; an LLM may ignore it)."""


def _singular(word: str) -> str:
    for suffix, repl in (("ies", "y"), ("ches", "ch"), ("shes", "sh"), ("xes", "x"), ("ses", "s"), ("s", "")):
        if word.endswith(suffix) and len(word) > len(suffix) + 2:
            return word[: -len(suffix)] + repl
    return word


def normalise(text: str) -> list[str]:
    """Lower-case singular word tokens of `text`; numbers are tokens of their own (``"aux_1"`` -> aux, 1), so
    names that differ by a number stay apart."""
    return [_singular(w) for w in re.findall(r"[a-z]+|[0-9]+", text.lower())]


def _contains(tokens: list[str], phrase: list[str]) -> bool:
    n = len(phrase)
    return any(tokens[i : i + n] == phrase for i in range(len(tokens) - n + 1))


class VocabularyExtractor:
    """Offline extractor: an object is task-relevant when its name or one of its synonyms occurs in the
    instruction (case-, plural- and separator-insensitive). Returns canonical object names, in vocabulary order.
    """

    def extract(self, instruction: str, vocabulary: dict[str, tuple[str, ...]]) -> list[str]:
        tokens = normalise(instruction)
        found = []
        for name, synonyms in vocabulary.items():
            phrases = {name.replace("_", " "), *synonyms}
            if any(_contains(tokens, normalise(p)) for p in phrases if normalise(p)):
                found.append(name)
        return found


class LLMExtractor:
    """The paper's LLM entity enumeration through an OpenAI-compatible chat endpoint, cached on disk.

    Args:
        base_url: endpoint root, e.g. ``http://localhost:8000/v1`` (``/chat/completions`` is appended).
        model: model name sent to the endpoint.
        cache_dir: folder of cached answers (one JSON file per prompt); a cached answer never calls the server.
        api_key: sent as a bearer token when given.
        timeout: seconds per request.
    """

    def __init__(self, base_url: str, model: str, cache_dir: str | Path = "~/.cache/sg_bench/llm",
                 api_key: str | None = None, timeout: float = 30.0):
        if not base_url.startswith(("http://", "https://")):
            raise ConfigError(f"base_url={base_url!r} must start with http:// or https://")
        self.base_url, self.model = base_url.rstrip("/"), model
        self.cache_dir = Path(cache_dir).expanduser()
        self.api_key, self.timeout = api_key, timeout

    def prompt(self, instruction: str) -> str:
        return PAPER_PROMPT.format(task=instruction) + ANSWER_FORMAT

    def _cache_path(self, prompt: str) -> Path:
        key = hashlib.sha256(json.dumps([self.base_url, self.model, prompt]).encode()).hexdigest()[:24]
        return self.cache_dir / f"{key}.json"

    def extract(self, instruction: str, vocabulary: dict[str, tuple[str, ...]] | None = None) -> list[str]:
        prompt = self.prompt(instruction)
        path = self._cache_path(prompt)
        if path.exists():
            return json.loads(path.read_text())["entities"]
        body = json.dumps({"model": self.model, "temperature": 0,
                           "messages": [{"role": "user", "content": prompt}]}).encode()
        headers = {"Content-Type": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        request = urllib.request.Request(f"{self.base_url}/chat/completions", data=body, headers=headers)
        try:
            with urllib.request.urlopen(request, timeout=self.timeout) as response:
                answer = json.loads(response.read())
        except (urllib.error.URLError, TimeoutError) as exc:
            raise ConnectionError(
                f"LLM endpoint {self.base_url} did not answer ({exc}); start it, fix base_url, or use the offline "
                "VocabularyExtractor"
            ) from exc
        try:
            content = answer["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError) as exc:
            raise ValueError(f"unexpected answer from {self.base_url}: {str(answer)[:200]}") from exc
        entities = parse_entity_list(content)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"prompt": prompt, "model": self.model, "answer": content, "entities": entities}))
        tmp.replace(path)
        return entities


def parse_entity_list(content: str) -> list[str]:
    """Entity names from an LLM answer: a JSON list if there is one, else a numbered/bulleted/comma list."""
    match = re.search(r"\[[^\[\]]*\]", content)
    if match:
        try:
            items = json.loads(match.group(0))
            return [str(x).strip().lower() for x in items if str(x).strip()]
        except json.JSONDecodeError:
            pass
    parts = re.split(r"[\n,;]+", content)
    items = [re.sub(r"^\s*(?:[-*\u2022]|\d+[.)])\s*", "", p).strip().strip(".").lower() for p in parts]
    return [p for p in items if p and len(p.split()) <= 4]


def resolve_entities(words: list[str], vocabulary: dict[str, tuple[str, ...]]) -> dict[str, list[str]]:
    """Entity word -> the env objects it names (by name or synonym, plural-insensitive).

    Distinct objects named distinctly stay apart. A word that is some object's own name claims only the
    objects it names that way (``"ball"`` claims ``ball``, not ``target_ball``, of which it is a word); a word
    claims an object only at the most specific level any word reaches for it (own name before synonym), so
    with ``["target_ball", "ball"]`` each claims its own body; words tied at one level share the object. Words
    naming nothing map to an empty list (an LLM may name objects the scene does not have)."""
    level: dict[str, dict[str, int]] = {}
    for word in words:
        w = normalise(word)
        level[word] = {}
        if not w:
            continue
        for name, synonyms in vocabulary.items():
            if normalise(name.replace("_", " ")) == w:
                level[word][name] = 2
            elif any(normalise(p) == w for p in synonyms):
                level[word][name] = 1
        if 2 in level[word].values():  # the word is a name: it names those objects only
            level[word] = {name: lv for name, lv in level[word].items() if lv == 2}
    best: dict[str, int] = {}
    for matches in level.values():
        for name, lv in matches.items():
            best[name] = max(best.get(name, 0), lv)
    return {word: [name for name in vocabulary if level[word].get(name, 0) == best.get(name, -1)]
            for word in words}

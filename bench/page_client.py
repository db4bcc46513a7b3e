"""The requests a browser page makes: a component's event, found by its ``elem_id``, run
through Gradio's queue in one browser session, then the events chained after it (``.then``),
as the page's script runs them. For the tabs whose events are the page's own (clicks on
images, table rows), which ``gradio_client`` does not call.

The page keeps each component's value and sends it as that component's input; so does this
client, from the page's configuration and every result since. State inputs are sent empty:
the server holds them per session. Like the page, it holds the session's heartbeat stream
open until it closes, so the server sees the session end.
"""

from __future__ import annotations

import json
import secrets
import threading
from pathlib import Path

import httpx


class EventFailed(RuntimeError):
    """An event ended with an error; its message is the one the page would show."""


class PageClient:
    def __init__(self, url: str, timeout: float = 300):
        self.url = url.rstrip("/")
        self.http = httpx.Client(timeout=timeout)
        config = self.http.get(f"{self.url}/config").raise_for_status().json()
        self.api = self.url + config.get("api_prefix", "/gradio_api")
        components = config["components"]
        self.ids = {c["props"]["elem_id"]: c["id"] for c in components if c["props"].get("elem_id")}
        self.values = {c["id"]: c["props"].get("value") for c in components}
        self.stateful = {c["id"] for c in components if c["type"] == "state"}
        self.dependencies = config["dependencies"]
        self.session_hash = secrets.token_hex(8)
        self._heartbeat = httpx.Client(timeout=httpx.Timeout(10, read=None))
        threading.Thread(target=self._beat, daemon=True).start()

    def _beat(self) -> None:
        try:
            beat = f"{self.api}/heartbeat/{self.session_hash}"
            with self._heartbeat.stream("GET", beat) as beats:
                for _ in beats.iter_lines():
                    pass
        except (httpx.HTTPError, RuntimeError):
            pass  # closed: the server sees the session end

    def close(self) -> None:
        self._heartbeat.close()
        self.http.close()

    def upload(self, path: Path) -> dict:
        """A file sent as the page sends a dropped file: the value for a file input."""
        with open(path, "rb") as handle:
            response = self.http.post(f"{self.api}/upload", files={"files": (path.name, handle)})
        server_path = response.raise_for_status().json()[0]
        return {"path": server_path, "orig_name": path.name, "meta": {"_type": "gradio.FileData"}}

    def set(self, elem_id: str, value) -> None:
        """What the user typed or picked in a component."""
        self.values[self.ids[elem_id]] = value

    def value(self, elem_id: str):
        """What the page shows in a component now."""
        return self.values[self.ids[elem_id]]

    def trigger(self, elem_id: str, event: str, event_data=None) -> list:
        """Run the event of ``elem_id`` and its chain; the first step's outputs."""
        target = self.ids[elem_id]
        steps = [d for d in self.dependencies if [target, event] in d["targets"]]
        if not steps:
            raise KeyError(f"{elem_id} has no {event} event")
        first = None
        for step in steps:
            outputs = self._run_chain(step, event_data, target)
            first = outputs if first is None else first
        return first

    def _run_chain(self, step: dict, event_data, target) -> list:
        outputs = self._run(step, event_data, target) if step["backend_fn"] else []
        for after in self.dependencies:
            if after["trigger_after"] == step["id"] and not after["trigger_only_on_failure"]:
                self._run_chain(after, None, target)
        return outputs

    def _run(self, step: dict, event_data, target) -> list:
        data = [None if i in self.stateful else self.values.get(i) for i in step["inputs"]]
        body = {
            "data": data,
            "event_data": event_data,
            "fn_index": step["id"],
            "trigger_id": target,
            "session_hash": self.session_hash,
        }
        self.http.post(f"{self.api}/queue/join", json=body).raise_for_status()
        result = self._completion()
        if not result.get("success"):
            raise EventFailed(result.get("output", {}).get("error") or "the event failed")
        outputs = result["output"]["data"]
        for component, value in zip(step["outputs"], outputs, strict=False):
            self._keep(component, value)
        return outputs

    def _completion(self) -> dict:
        """Read the session's stream until an event completes (one event at a time)."""
        stream = f"{self.api}/queue/data"
        with self.http.stream("GET", stream, params={"session_hash": self.session_hash}) as lines:
            for line in lines.iter_lines():
                if not line.startswith("data:"):
                    continue
                message = json.loads(line[5:])
                if message.get("msg") == "process_completed":
                    return message
                if message.get("msg") == "unexpected_error":
                    raise EventFailed(message.get("message", "unexpected error"))
        raise EventFailed("the stream ended before the event completed")

    def _keep(self, component: int, value) -> None:
        if component in self.stateful:
            return
        if isinstance(value, dict) and value.get("__type__") == "update":
            if "value" in value:
                self.values[component] = value["value"]
        else:
            self.values[component] = value

"""The secure profile: Zenoh user/password authentication and access control on the router, and a
MAVLink signing key.

Every service logs in to the router with its own user name (`twin`, `cloud`, `agent-<k>`, and
`observer` for the launcher and recorders). The router's access-control list denies by default and
allows:
- everyone: to subscribe, query and watch liveliness under `uavmec/**`, and to receive what others
  were allowed to publish;
- each service: to publish (put), declare its liveliness token and answer queries only under its
  own keys, the topics `protocol.keys.Topic.publisher` gives it: agent k under its own `uav/k/...`
  (action, telemetry, experience, planner-experience, pose) and `health/agent-k`; the cloud under
  `cloud/...` (allocations, policy, weights; it answers weight queries); the twin `meta`, `twin/...` and
  the twin's per-UAV keys `uav/*/{collect,square}` (it answers meta and handover queries).
So an agent cannot speak for another UAV, and only the cloud can publish allocations and weights: a
forbidden put is dropped by the router and never delivered.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any

from protocol.keys import CLOCK, QUERYABLES, Topic, agent_service

OBSERVER = "observer"
MEET = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]


def service_users(uavs: int) -> list[str]:
    return ["twin", "cloud", *(agent_service(k) for k in range(uavs)), OBSERVER]


def own_keys(user: str) -> tuple[list[str], list[str]]:
    """(keys `user` may put under, keys it may answer queries on), for any run id."""
    run = "uavmec/*"
    role = "agent" if user.startswith("agent-") else user
    if role not in ("twin", "cloud", "agent"):
        return [], []
    own = user.removeprefix("agent-") if role == "agent" else "*"  # agent k: its own uav/k/ only

    def key(t: Topic) -> str:
        return f"{run}/{t.value.replace('uav/*/', f'uav/{own}/')}"

    puts = [key(t) for t in Topic if t.publisher == role and t.put] + [f"{run}/health/{user}"]
    return puts, [key(t) for t, who in QUERYABLES.items() if who == role]


def access_control(users: list[str]) -> dict[str, Any]:
    rules: list[dict[str, Any]] = [
        {"id": "meet", "permission": "allow", "flows": ["ingress", "egress"], "messages": MEET,
         "key_exprs": ["uavmec/**"]},
        {"id": "deliver", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "reply", "liveliness_token", "declare_queryable"], "key_exprs": ["uavmec/**"]},
    ]
    subjects: list[dict[str, Any]] = [{"id": "everyone", "usernames": users}]
    policies: list[dict[str, Any]] = [{"rules": ["meet", "deliver"], "subjects": ["everyone"]}]
    for user in users:
        puts, answers = own_keys(user)
        names = [f"{user}-alive"]
        alive = {OBSERVER: ["recorder", "launcher", "replay"], "twin": ["twin", CLOCK]}.get(user, [user])
        rules.append({"id": f"{user}-alive", "permission": "allow", "flows": ["ingress"],
                      "messages": ["liveliness_token"], "key_exprs": [f"uavmec/*/alive/{a}" for a in alive]})
        if puts:
            names.append(f"{user}-put")
            rules.append({"id": f"{user}-put", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                          "key_exprs": puts})
        if answers:
            names.append(f"{user}-answer")
            rules.append({"id": f"{user}-answer", "permission": "allow", "flows": ["ingress"],
                          "messages": ["declare_queryable", "reply"], "key_exprs": answers})
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"rules": names, "subjects": [user]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


class Profile:
    """The files of a secure profile in one directory (written by `write_profile`)."""

    def __init__(self, root: Path) -> None:
        self.root = root

    @property
    def router_config(self) -> Path:
        return self.root / "router.json"

    def client_config(self, user: str) -> Path:
        return self.root / f"{user}.json"

    @property
    def mavlink_key(self) -> Path:
        return self.root / "mavlink.key"

    def client_extra(self, user: str) -> dict[str, Any]:
        extra: dict[str, Any] = json.loads(self.client_config(user).read_text())
        return extra


def _write_private(path: Path, text: str | bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(text.encode() if isinstance(text, str) else text)


def write_profile(root: Path, uavs: int) -> Profile:
    """Fresh random credentials for every service of a K-UAV run, the router's configuration with its
    access-control list, one client configuration per service, and a MAVLink signing key (mode 0600)."""
    root.mkdir(parents=True, exist_ok=True)
    prof = Profile(root)
    users = service_users(uavs)
    passwords = {u: secrets.token_hex(16) for u in users}
    dictionary = root / "credentials.txt"
    _write_private(dictionary, "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    router = {"transport": {"auth": {"usrpwd": {"user": "router", "password": secrets.token_hex(16),
                                                "dictionary_file": str(dictionary.resolve())}}},
              "access_control": access_control(users)}
    _write_private(prof.router_config, json.dumps(router, indent=1))
    for u, p in passwords.items():
        _write_private(prof.client_config(u), json.dumps({"transport": {"auth": {"usrpwd": {"user": u,
                                                                                         "password": p}}}}))
    _write_private(prof.mavlink_key, secrets.token_bytes(32))
    return prof

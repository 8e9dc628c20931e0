"""The router's access control, generated from the key layout of ``common/transport.py``.

Default deny: a link may do only what its certificate's role needs for its own UAV
(issue #9).  Zenoh checks every message where it enters the router (ingress) and where
it leaves it towards a link (egress); a put or declaration that no rule allows is
dropped silently, so a stranger learns nothing and reaches nobody.  A publisher sends
only when it knows of a matching subscriber, so each writer is also told (egress
``declare_subscriber``) of the subscribers on the keys it may write.  The router's own
session (the relay, when it is the router) is not a link and is not filtered.

    uav.<id>     put uav/tx/*;   subscribe and receive uav/rx/*;   its liveliness token
    cloud.<id>   put cloud/tx/*; subscribe and receive cloud/rx/*; its liveliness token
                 (``cloud``, or ``standby`` for a hot standby)
    relay        subscribe and receive */tx/*; put */rx/* and relay/events; serve
                 relay/control (when the relay is a client of a separate router)
    operator     query relay/control and cloud/control, receive the replies; watch
                 relay/events
    cloud.<id>   also: serve cloud/control (``cloudwing cloud set``, issue #10); query
                 and serve cloud/handover (a shard joining in flight, issue #10)
    everyone     watch the flight's liveliness tokens (who is up), nothing else

Every key is under ``cloudwing/<id>/``: nobody can read or write another UAV's keys.
The fleet trunks (``common/trunk.py``) are the exception, and only for fleet-wide
certificates: the Cloud shards' (``cloud.fleet``) read ``_trunk/cloud/rx`` and write
``_trunk/cloud/tx/*``, the lab's emulator (``uav.fleet``) the same under ``_trunk/uav``,
the relay the other way round.  A shard may serve any UAV of its fleet anyway; a lone
UAV's certificates get no trunk rule.
"""

from __future__ import annotations

from typing import Any

from cloudwing.common.pki import common_name
from cloudwing.common.transport import ROOT

# role -> [(flow, messages, key suffixes under cloudwing/<id>/)]
_LIVELINESS_WATCH = [("ingress", ["declare_liveliness_subscriber", "liveliness_query"],
                      ["alive/**"]),
                     ("egress", ["liveliness_token", "reply"], ["alive/**"])]
def _endpoint(node: str) -> list[tuple[str, list[str], list[str]]]:
    """What the UAV or the Cloud may do: write its own tx keys (and hear of their
    subscribers), subscribe to and receive its own rx keys, hold its own token."""
    return [("ingress", ["put"], [f"{node}/tx/*"]),
            ("egress", ["declare_subscriber"], [f"{node}/tx/*"]),
            ("ingress", ["declare_subscriber"], [f"{node}/rx/*"]),
            ("egress", ["put"], [f"{node}/rx/*"]),
            ("ingress", ["liveliness_token"], [f"alive/*/{n}" for n in _TOKENS[node]]),
            *_LIVELINESS_WATCH]


_TOKENS = {"uav": ["uav"], "cloud": ["cloud", "standby"]}   # a Cloud may be the hot standby


GRANTS: dict[str, list[tuple[str, list[str], list[str]]]] = {
    "uav": _endpoint("uav"),
    "cloud": [*_endpoint("cloud"),
              ("ingress", ["declare_queryable", "reply"], ["cloud/control"]),
              ("egress", ["query"], ["cloud/control"]),
              # a shard joining in flight asks the UAV's other Clouds (cloud_node.handover)
              ("ingress", ["declare_queryable", "reply", "query"], ["cloud/handover"]),
              ("egress", ["declare_queryable", "reply", "query"], ["cloud/handover"])],
    "relay": [("ingress", ["declare_subscriber"], ["uav/tx/*", "cloud/tx/*"]),
              ("egress", ["put"], ["uav/tx/*", "cloud/tx/*"]),
              ("ingress", ["put"], ["uav/rx/*", "cloud/rx/*", "relay/events"]),
              ("egress", ["declare_subscriber"], ["uav/rx/*", "cloud/rx/*", "relay/events"]),
              ("ingress", ["declare_queryable", "reply"], ["relay/control"]),
              ("egress", ["query"], ["relay/control"]),
              ("ingress", ["liveliness_token"], ["alive/*/relay"]), *_LIVELINESS_WATCH],
    "operator": [("ingress", ["query"], ["relay/control", "cloud/control"]),
                 ("egress", ["declare_queryable"], ["relay/control", "cloud/control"]),
                 ("egress", ["reply"], ["relay/control", "cloud/control"]),
                 ("ingress", ["declare_subscriber"], ["relay/events"]),
                 ("egress", ["put"], ["relay/events"]), *_LIVELINESS_WATCH],
}
NODE_ROLES = ("uav", "cloud", "relay", "operator")


def _trunk_grants(side: str, relay: bool) -> list[tuple[str, list[str], list[str]]]:
    """A side's trunk rules (keys under cloudwing/_trunk/): its processes write tx/* and
    read rx, the relay the other way round."""
    mine, theirs = (f"{side}/rx", f"{side}/tx/*") if relay else (f"{side}/tx/*", f"{side}/rx")
    return [("ingress", ["put"], [mine]), ("egress", ["declare_subscriber"], [mine]),
            ("ingress", ["declare_subscriber"], [theirs]), ("egress", ["put"], [theirs])]


def router_acl(uav_ids: list[str] | tuple[str, ...],
               shared: dict[str, list[str]] | None = None) -> dict[str, Any]:
    """The ``access_control`` section of the router's Zenoh config for these UAVs.
    ``shared``: role -> certificate names that hold the role for *every* one of them (a
    fleet's Cloud shards ``cloud.fleet``, its lab emulator ``uav.fleet``; issue #10)."""
    acl: dict[str, Any] = {"enabled": True, "default_permission": "deny", "rules": [],
                           "subjects": [], "policies": []}
    for uav_id in uav_ids:
        for role in NODE_ROLES:
            cn = common_name(role, uav_id)
            _policy(acl, role, uav_id, [cn, *((shared or {}).get(role, []))], GRANTS[role],
                    subject=f"{cn}@{uav_id}")
    relay = [common_name("relay", "")]
    for side in ("cloud", "uav"):      # a fleet's certificates of that side: its trunk
        fleet = (shared or {}).get(side, [])
        if fleet:
            _policy(acl, side, "_trunk", fleet, _trunk_grants(side, False))
            _policy(acl, f"relay-{side}", "_trunk", relay, _trunk_grants(side, True))
    return acl


def _policy(acl: dict[str, Any], role: str, chunk: str, cns: list[str],
            grants: list[tuple[str, list[str], list[str]]], subject: str = "") -> None:
    """``grants`` (keys under cloudwing/<chunk>/) for the certificates ``cns``: their
    rules, their subject (once) and the policy joining them."""
    subject = subject or f"{role}@{chunk}"
    if not any(s["id"] == subject for s in acl["subjects"]):
        acl["subjects"].append({"id": subject, "cert_common_names": list(cns)})
    ids = []
    for i, (flow, messages, suffixes) in enumerate(grants):
        rid = f"{role}-{chunk}-{i}"
        acl["rules"].append({"id": rid, "permission": "allow", "flows": [flow],
                             "messages": messages,
                             "key_exprs": [f"{ROOT}/{chunk}/{s}" for s in suffixes]})
        ids.append(rid)
    acl["policies"].append({"id": f"{role}-{chunk}", "rules": ids, "subjects": [subject]})

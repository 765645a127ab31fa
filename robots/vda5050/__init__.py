"""``refcart vda5050``: refcart robots as VDA 5050 vehicles on an MQTT broker (docs/vda5050.md).

- :mod:`robots.vda5050.rest`: the REST service, as the adapter uses it (httpx, bearer token);
- :mod:`robots.vda5050.vehicle`: one vehicle's order bookkeeping, refusals, instant actions and state,
  free of MQTT (unit-testable with a fake service);
- :mod:`robots.vda5050.adapter`: the MQTT side (one paho client per vehicle, its last will) and the loop;
- :mod:`robots.vda5050.cli`: the sub-command.
"""

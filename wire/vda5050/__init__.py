"""VDA 5050 (2.0.0 and 2.1.0) over MQTT: topics, headers, the official JSON Schemas and the checks they miss.

This package is the reusable message layer of refcart's VDA 5050 support: it knows no refcart service, no
MQTT client and no maths, so that the vehicle adapter (:mod:`robots.vda5050`) and a future refcart *master*
for third-party vehicles share it.

- :mod:`wire.vda5050.topics`: ``interface/v2/manufacturer/serial/<topic>``;
- :mod:`wire.vda5050.schemas`: the vendored schemas (``schemas/<version>/``) and :func:`validate`;
- :mod:`wire.vda5050.orders`: what the schemas cannot say (sequenceId continuity, edges = nodes - 1,
  release order, stitching of an update);
- :mod:`wire.vda5050.messages`: the header stamper and builders of state, connection, factsheet,
  visualization, errors and action states.
"""

from wire.vda5050.schemas import SUPPORTED_VERSIONS, validate
from wire.vda5050.topics import Topics

__all__ = ["SUPPORTED_VERSIONS", "Topics", "validate"]

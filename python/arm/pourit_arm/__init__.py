"""pourit-arm: the arm side of pourit's command lifetime contract (docs/arm.md).

``wire`` decodes ``pourit.v1.Command`` by hand, ``gate`` decides which commands may act (pure),
``client`` feeds the gate from Zenoh, ``cli`` is ``pourit-arm watch``.
"""

__version__ = "0.1.0"

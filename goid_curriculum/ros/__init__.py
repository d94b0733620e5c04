"""A small rclpy-like ROS 2 runtime that speaks ROS 2 Jazzy's wire protocol over Cyclone DDS.

rclpy cannot be installed here, so nodes talk to the DDS directly, exactly as rmw_cyclonedds_cpp
does (docs/design.md §2): ``rt/`` topics, ``rq/…Request`` / ``rr/…Reply`` services with
the 16-byte guid+seq header, XCDR1 final keyless types named ``pkg::msg::dds_::Type_``, participant
USER_DATA ``enclave=/;``, endpoint ``typehash=RIHS01_…;`` and ``ros_discovery_info`` so ROS 2 tools
list our nodes. Usage::

    from goid_curriculum import ros

    rest = ros.init(args=None)                      # parses --ros-args ... --; returns the other argv
    String = ros.get_type("std_msgs/msg/String")    # any Jazzy common_interfaces msg, by name
    Collect = ros.get_type("goid_interfaces/srv/Collect")   # services: .Request / .Response
    node = ros.Node("talker", namespace="/")
    pub = node.create_publisher(String, "/chatter", ros.qos.DEFAULT)   # or an int depth
    pub.publish(String(data="hi"))
    node.create_subscription(String, "/chatter", lambda msg: print(msg.data), 10)
    node.create_service(Collect, "/sim/collect", handler)    # handler(request, response) -> response
    cli = node.create_client(Collect, "/sim/collect")
    cli.wait_for_service(timeout_sec=5.0)
    response = cli.call(Collect.Request(), timeout_sec=30.0)  # ros.ServiceTimeout on timeout
    node.declare_parameter("batch_size", 64, description="...", validator=lambda v: v > 0 or "must be > 0")
    node.get_logger().info("hello")                  # stderr and /rosout
    ros.spin(node)                                   # returns on SIGINT / SIGTERM / ros.shutdown()
    node.destroy_node(); ros.shutdown()

Threading model (why no call can deadlock on its own reply):

- One process-wide DDS participant and one receive thread that waits on every reader.
- Subscription messages, service requests and timers are queued per node and run by whichever
  executor spins that node (``spin``, ``spin_once``, ``SingleThreadedExecutor``,
  ``MultiThreadedExecutor``). Messages are decoded in the executor thread.
- Service replies complete the client's :class:`Future` directly on the receive thread, so
  ``Client.call`` works from any thread, spun or not, including inside another callback.
- ``MultiThreadedExecutor`` runs callbacks of different nodes in parallel and those of one node one
  at a time; use it when one in-process node's handler calls another in-process node's service
  (``goid train``): with a single thread the inner service could never be served.
- Subscriptions queue every message they receive until an executor runs them (the DDS history depth
  limits only what waits inside DDS): spin every node that subscribes.
- A service is ready for clients (``wait_for_service``) once its node's constructor has returned, a
  subclass's included: its reply writer is made then. Requests sent earlier are kept in the node's
  queue and answered when an executor spins the node.

Arrays: numeric ``T[]`` and ``T[N]`` fields are numpy arrays after deserialization and accept numpy
arrays, lists or bytes when serializing; a 20 MB response is encoded and decoded in milliseconds.
"""

# Where each public name lives. The package loads a module on first use of one of its names, so the pure
# pieces (interface_packages, definitions: message definitions, which the bag reader and the package's
# own __init__ use) load without Cyclone DDS; `ros.Node` and the rest load the runtime as before.
_EXPORTS = {
    "qos": "goid_curriculum.ros.qos",
    "RosArgumentError": "goid_curriculum.ros.arguments",
    "SerializationError": "goid_curriculum.ros.cdr",
    "deserialize": "goid_curriculum.ros.cdr",
    "serialize": "goid_curriculum.ros.cdr",
    "cyclone_config": "goid_curriculum.ros.config",
    "loopback_env": "goid_curriculum.ros.config",
    "get_context": "goid_curriculum.ros.context",
    "init": "goid_curriculum.ros.context",
    "ok": "goid_curriculum.ros.context",
    "shutdown": "goid_curriculum.ros.context",
    "Executor": "goid_curriculum.ros.executors",
    "MultiThreadedExecutor": "goid_curriculum.ros.executors",
    "SingleThreadedExecutor": "goid_curriculum.ros.executors",
    "get_global_executor": "goid_curriculum.ros.executors",
    "spin": "goid_curriculum.ros.executors",
    "spin_after_shutdown": "goid_curriculum.ros.executors",
    "spin_once": "goid_curriculum.ros.executors",
    "spin_until_future_complete": "goid_curriculum.ros.executors",
    "Future": "goid_curriculum.ros.futures",
    "ServiceTimeout": "goid_curriculum.ros.futures",
    "Logger": "goid_curriculum.ros.logging",
    "ActionClient": "goid_curriculum.ros.action",
    "ActionServer": "goid_curriculum.ros.action",
    "Client": "goid_curriculum.ros.node",
    "DuplicateNodeError": "goid_curriculum.ros.node",
    "MessageInfo": "goid_curriculum.ros.node",
    "Node": "goid_curriculum.ros.node",
    "Publisher": "goid_curriculum.ros.node",
    "Service": "goid_curriculum.ros.node",
    "SetParametersResult": "goid_curriculum.ros.node",
    "Subscription": "goid_curriculum.ros.node",
    "Timer": "goid_curriculum.ros.node",
    "TopicEndpointInfo": "goid_curriculum.ros.node",
    "Parameter": "goid_curriculum.ros.parameters",
    "ParameterError": "goid_curriculum.ros.parameters",
    "ParameterType": "goid_curriculum.ros.parameters",
    "DurabilityPolicy": "goid_curriculum.ros.qos",
    "HistoryPolicy": "goid_curriculum.ros.qos",
    "QoSProfile": "goid_curriculum.ros.qos",
    "ReliabilityPolicy": "goid_curriculum.ros.qos",
    "Message": "goid_curriculum.ros.typesys",
    "ServiceType": "goid_curriculum.ros.typesys",
    "TypeNotFound": "goid_curriculum.ros.typesys",
    "get_type": "goid_curriculum.ros.typesys",
    "msgdef": "goid_curriculum.ros.typesys",
    "register_service_definition": "goid_curriculum.ros.typesys",
    "type_hash": "goid_curriculum.ros.typesys",
}


def __getattr__(name: str):
    """Load the module that defines `name` (PEP 562) and keep the name here."""
    import importlib

    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = importlib.import_module(_EXPORTS[name])
    value = module if _EXPORTS[name].endswith("." + name) else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(list(globals()) + list(_EXPORTS))


__all__ = [
    "ActionClient",
    "ActionServer",
    "Client",
    "DuplicateNodeError",
    "DurabilityPolicy",
    "Executor",
    "Future",
    "HistoryPolicy",
    "Logger",
    "Message",
    "MessageInfo",
    "MultiThreadedExecutor",
    "Node",
    "Parameter",
    "ParameterError",
    "ParameterType",
    "Publisher",
    "QoSProfile",
    "ReliabilityPolicy",
    "RosArgumentError",
    "SerializationError",
    "Service",
    "ServiceTimeout",
    "ServiceType",
    "SetParametersResult",
    "SingleThreadedExecutor",
    "Subscription",
    "Timer",
    "TopicEndpointInfo",
    "TypeNotFound",
    "cyclone_config",
    "deserialize",
    "get_context",
    "get_global_executor",
    "get_type",
    "init",
    "loopback_env",
    "msgdef",
    "register_service_definition",
    "ok",
    "qos",
    "serialize",
    "shutdown",
    "spin",
    "spin_after_shutdown",
    "spin_once",
    "spin_until_future_complete",
    "type_hash",
]

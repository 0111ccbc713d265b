"""Deployment over CAN (or ROS 2): the DBC, the simulated robot on the bus, and the controller runner with its safety layer.

Floor 5 of ``ARCHITECTURE.md``, beside ``eval`` and ``train``: it imports the env and the floors below it, never
evaluation or training; the controller comes in as a ``Predictor`` that the caller (``wheelleg deploy``) builds.

| module        | what                                                                                   |
|---------------|----------------------------------------------------------------------------------------|
| `wheelleg.dbc`| the bus: IDs, signals with unit / scale / range, cycle times (GenMsgCycleTime)          |
| `dbc`         | strict encoding, validated decoding (checksum, range), DBC signals <-> `SensorFrame` (SI) |
| `bus`         | open a python-can bus by interface and channel                                          |
| `transport`   | the part the runner and the robot are given: CAN frames (`CanTransport`) or ROS 2        |
| `ros2`        | the ROS 2 transports (rclpy, imported only there; the `ros2` extra)                      |
| `ros2_msgs`   | topics, types, QoS, frames; DBC messages <-> ROS 2 messages (pure Python)                 |
| `mcap_log`    | MCAP logs with ROS 2 schemas, on either transport (the `mcap` extra)                     |
| `clock`       | injected clocks: monotonic (real time) and lock-step (simulated time)                   |
| `safety`      | staleness, alive counters, plausibility, the command limiter                            |
| `sim_robot`   | MuJoCo as the robot and its vehicle controller on the bus                               |
| `runner`      | the fixed-rate loop: frames -> observation -> controller -> limited commands, safe stops |
| `controller`  | the Predictor the caller hands in, checked against the bus (no evaluation or training import) |
| `sil`         | runner + simulated robot in one process (lock-step or real time)                        |
| `faults`      | fault injection for tests (drop, silence, corrupt, out-of-range, bus errors)            |
| `recording`   | candump-compatible bus logs (ASC / BLF / candump) and optional rerun recordings          |
| `cli`         | `wheelleg sim-robot`, `wheelleg deploy` and `wheelleg ros2-topics`                      |

See ``README.md`` in this folder for the bus layout and the safety behaviour.
"""

"""Deployment over CAN: the DBC, the simulated robot on the bus, and the controller runner with its safety layer.

| module        | what                                                                                   |
|---------------|----------------------------------------------------------------------------------------|
| `wheelleg.dbc`| the bus: IDs, signals with unit / scale / range, cycle times (GenMsgCycleTime)          |
| `dbc`         | strict encoding, validated decoding (checksum, range), DBC signals <-> `SensorFrame` (SI) |
| `bus`         | open a python-can bus by interface and channel                                          |
| `clock`       | injected clocks: monotonic (real time) and lock-step (simulated time)                   |
| `safety`      | staleness, alive counters, plausibility, the command limiter                            |
| `sim_robot`   | MuJoCo as the robot and its vehicle controller on the bus                               |
| `runner`      | the fixed-rate loop: frames -> observation -> controller -> limited commands, safe stops |
| `policy`      | controllers by name, ONNX policies (no code on load), SB3 zips (pickle, opt-in)         |
| `sil`         | runner + simulated robot in one process (lock-step or real time)                        |
| `faults`      | fault injection for tests (drop, silence, corrupt, out-of-range, bus errors)            |
| `recording`   | candump-compatible bus logs (ASC / BLF / candump) and optional rerun recordings          |
| `cli`         | `wheelleg sim-robot` and `wheelleg deploy`                                              |

See ``README.md`` in this folder for the bus layout and the safety behaviour.
"""

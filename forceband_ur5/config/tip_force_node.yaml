tip_force_node:
  ros__parameters:
    backend: sim                # paxini (four Serial Converter Boards), serial (generic line protocol) or sim
    ports: [/dev/ttyUSB1, /dev/ttyUSB2, /dev/ttyUSB3, /dev/ttyUSB4]   # one per Paxini board; serial: the first
    sensor_jaws: [0, 0, 1, 1]   # jaw of each sensor (two per fingertip, as in the paper)
    counts_per_newton: 10.0     # Paxini Fz counts per newton (vendor calibration sheet of your sensors)
    baudrate: 921600            # Paxini default; a generic serial sensor: its own baud rate
    rate_hz: 250.0              # >= 200 Hz
    zero_on_start: true         # Paxini: zero the sensors at start (fingers must be unloaded)
    sim_object: mustard         # sim: the Table-2 object between the jaws
    reconnect_period_s: 1.0

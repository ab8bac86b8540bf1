replay:
  ros__parameters:
    bag: ""                 # rosbag2 directory to replay (required)
    rate: 1.0               # 2.0 = twice real time
    topics: [""]            # empty: every topic in the bag
    loop: false
    start_delay_s: 0.5      # let subscribers connect before the first message
    exit_when_done: true

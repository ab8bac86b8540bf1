plan_player_node:
  ros__parameters:
    object: mustard             # Table-2 object the scripted plan is made for
    plan: force                 # binary, continuous or force (plans.py)
    rate_hz: 100.0
    seed: 0

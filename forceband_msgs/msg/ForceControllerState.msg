# The grip-force controller (paper appendix E): phase, the policy-pause handshake and the loop's signals.
std_msgs/Header header
uint8 PHASE_OPEN=0
uint8 PHASE_PRE_GRASP=1
uint8 PHASE_TRACKING=2
uint8 PHASE_RELEASE=3
uint8 PHASE_FAULT=4
uint8 phase
string phase_name
bool policy_paused            # true: the policy must hold (pre-grasp adjustment or fault); false: run
float32 target_force_n        # the force being tracked (pre-grasp force during PRE_GRASP)
float32 measured_force_n
float32 aperture_mm           # measured jaw aperture
float32 commanded_aperture_mm
float32 stiffness_n_per_mm    # estimated object + gripper series stiffness used for the PD gain
string message                # last transition reason

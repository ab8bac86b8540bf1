"""The synthetic subject: a physiologically grounded stand-in for a person wearing the ForceBand.

It produces what the band, its IMU and the fingertip sensors would record while someone performs the
paper's actions (pinch/grasp, pick-and-place, open/close, pour) with its gesture types (2-, 3-, 5-finger,
in-the-wild), so every stage of the pipeline can run and be tested without hardware.

The chain, one module per stage:
  scripts  - keyframed, minimum-jerk episodes: reach with aperture pre-shaping, contact ramps, holds and
             squeezes, transport, twisting and pouring rolls, release, return; grip force scales with object
             weight (slip limit x safety margin), with the inertial load while lifting, and with softness.
  muscles  - activations of the eight appendix-A muscles (EPB, ED, EPL, EI, FDP, FDS, FCR, FPL) plus four
             nuisance wrist/forearm muscles (ECU, FCU, ECR, PQ), from fingertip force through a synergy
             matrix and per-user power-law curves; extensor co-contraction with grip, extension while the
             hand opens, postural (anti-gravity) wrist activity set by hand orientation and carried mass and
             small corrective wrist activity - activity that is NOT fingertip force, the postural part of
             which only the IMU can explain. sEMG leads force (electromechanical delay, twitch dynamics).
  emg      - each muscle is band-limited Gaussian noise (20-60 Hz slow units, 55-120 Hz fast units) whose
             high-band share grows with activation (recruitment), scaled by activation; electrodes see a
             spatial mixture set by where they sit around the forearm (crosstalk), and the muscles slide
             under the band as the forearm rolls (the limb-position effect); per-user band rotation
             and jitter, channel gains, DC offsets with drift, 50/60 Hz hum with a harmonic, a 1-3 uV noise
             floor and low-frequency motion artifacts from wrist acceleration and roll; fatigue under
             sustained activity; each session re-dons the band (small rotation, gain and offset changes).
             The "even" layout's electrodes are evenly spaced, pick up wider, see thumb muscles mostly as
             tendon and see more of the nuisance muscles, so its channels are more alike and less
             informative.
  motion   - the wrist IMU: true orientation (with 8-12 Hz tremor), gyroscope equal to the rate between
             consecutive orientations (plus bias and noise), accelerometer = specific force in the sensor frame.
  render   - a simple egocentric RGB frame of table, object, hand and force bars.
  session  - simulate_session (one protocol) and SubjectStream (endless, paper action/gesture mix).

What it does not capture: real motor-unit action potential shapes and firing statistics (fatigue is a
lumped amplitude/spectrum effect), sweat and slow impedance changes within a session, the other hand,
finger kinematics beyond one aperture, lever-arm accelerations between wrist and IMU, or object dynamics
(slips never happen). Numbers are order-of-magnitude physiology, all in constants.py; a model that fits
this subject has learned the structure, not a person.

Everything is seeded: the same arguments give identical arrays, and a stream is the same whatever block
sizes it is read in.
"""
from forceband_driver.subject.constants import ACTIONS, GESTURES, LAYOUTS, OBJECTS
from forceband_driver.subject.profile import UserProfile
from forceband_driver.subject.render import render_frame
from forceband_driver.subject.session import SessionSignals, SubjectStream, simulate_session

__all__ = ["UserProfile", "SubjectStream", "simulate_session", "SessionSignals", "ACTIONS", "GESTURES",
           "LAYOUTS", "OBJECTS", "render_frame"]

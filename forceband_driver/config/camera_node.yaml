# camera_node: egocentric JPEG video on /camera/image/compressed, stamped on the host clock.
camera_node:
  ros__parameters:
    source: synthetic           # synthetic | /dev/video0 (V4L2 via OpenCV) | path/to/video.mp4
    width: 640
    height: 480
    fps: 30.0                   # a video file's own frame rate takes precedence
    jpeg_quality: 85
    frame_id: forceband_camera
    loop: true                  # restart a video file at its end
    user_index: 0               # synthetic: which simulated user the scene follows
    seed: 0

"""Robot recordings in, episodes out (paper Sec. IV-B): no ROS install, no simulator.

- :mod:`multiscope.recordings.robot_file`   the robot file (robot.yaml): set-up, objects, topics, contact settings
- :mod:`multiscope.recordings.bag`          reading ROS 1 / ROS 2 (sqlite3, MCAP) bags into checked numpy streams
- :mod:`multiscope.recordings.types`        message types (rosbags' stores plus the shipped franka_msgs)
- :mod:`multiscope.recordings.frames`       wrenches between frames, /tf_static look-ups
- :mod:`multiscope.recordings.signal`       kernels: noise fits, spikes, stillness, contact windows
- :mod:`multiscope.recordings.importer`     :func:`import_bag`: one episode action per contact window
- :mod:`multiscope.recordings.ft`           F/T bias and noise per axis (``multiscope ft-calibrate``)
- :mod:`multiscope.recordings.calibration`  arm-to-arm base calibration from joined hands (``multiscope calibrate``)
- :mod:`multiscope.recordings.writer`       writing bags (what the simulator's recordings use)

Reading and writing bags needs the ``bags`` extra (``pip install 'multiscope[bags]'``).
"""

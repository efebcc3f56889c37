"""multiscope: in-hand pose estimation of two grasped objects by touch alone.

The package follows the data flow of the method:

- :mod:`multiscope.models`     object models (meshes, surface samples, SDF, faces)
- :mod:`multiscope.robot`      robot description and forward kinematics (no simulator)
- :mod:`multiscope.episode`    observation and truth files
- :mod:`multiscope.estimator`  CPFGrasp, SCOPE, MultiSCOPE (never imports the simulator)
- :mod:`multiscope.sim`        the PyBullet world that produces episodes (optional extra)
- :mod:`multiscope.task`       the bolt task: the estimate put to use, checked against the truth
- :mod:`multiscope.experiments` trials, evaluation, reproductions and reports
- :mod:`multiscope.cli`        the ``multiscope`` command
"""

__version__ = "0.1.0"

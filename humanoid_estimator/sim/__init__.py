"""Ground truth from physics: Talos walking in MuJoCo, recorded to MCAP bags.

``model`` builds the MuJoCo model from the estimator's URDF; ``walking`` and ``scenarios`` plan
the motion (footsteps, ZMP, LIPM CoM, swing feet, IK, inverse-dynamics feedforward);
``controller`` closes the loop with a stiff joint PD at 1 kHz; ``sensors`` adds seeded noise;
``record`` writes the bag; ``run`` chains them and ``cli`` is ``humanoid-estimator-sim``.
"""

"""``vlash_pi05``: a vlash pi0.5 with its state projection, as a LeRobot policy type.

pi0.5 writes the state into its prompt; VLASH's optional zero-initialized state projection
(the authors') also adds the conditioning state to the action expert's adaRMS condition. A
checkpoint that has one is not a plain ``pi05``: LeRobot's `PI05Policy` would load it and
silently drop the projection, acting differently from ``vlash run`` / ``eval`` / ``serve``.
So it is exported as its own type, ``vlash_pi05``, in LeRobot's plugin layout
(``configuration_vlash_pi05`` / ``modeling_vlash_pi05``, found by LeRobot's
``get_policy_class`` naming convention; the ``lerobot_policy_vlash`` distribution registers
it for LeRobot's CLIs). LeRobot's ``from_pretrained`` and ``lerobot-eval`` then build it and
produce vlash's actions, or, without the plugin, refuse the unknown type.
"""

"""The clinician's view: the tracked hand in 3D in a local web page (viser), ROS-free.

:mod:`.scene` draws the subject's hand model and the status panel; the ROS node
``hand_viewer`` (:mod:`handtrack_ros.nodes.viewer`) and the bag player ``handtrack-view``
(:mod:`handtrack_ros.tools.view`) feed it :class:`.scene.ViewFrame` snapshots at the view's
own frame rate.
"""

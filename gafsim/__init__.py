"""gafsim: the PyBullet simulator and task suite used by the env plugin, ``gafdata sim`` and the
converter's replay.

``scene`` loads bodies and the Panda, ``fixtures`` writes the task objects' URDFs, ``cameras`` holds the rig
and renders it (``opengl`` converts between OpenGL/TinyRenderer matrices and K / T_cam_from_world),
``tasks`` the scripted tasks and their expert, ``sim`` steps a task, ``record`` writes demo folders.
"""

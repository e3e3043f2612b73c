"""The console scripts the package must install (fixed names; see setup.py)."""
CONSOLE_SCRIPTS: dict[str, str] = {
    'trajectory': 'formation_ros.nodes.trajectory:main',
    'leader': 'formation_ros.nodes.robot.node:leader_main',
    'follower': 'formation_ros.nodes.robot.node:follower_main',
    'robot_host': 'formation_ros.nodes.robot_host:main',
    'khepera_sim': 'formation_ros.nodes.khepera_sim:main',
    'sim_clock': 'formation_ros.nodes.sim_clock:main',
    'convoy': 'formation_ros.convoy.cli:main',
    'record': 'formation_ros.bag.record:main',
    'replay': 'formation_ros.bag.replay:main',
    'report': 'formation_ros.bag.report:main',
    'formation_sim': 'formation_ros.sim.cli:main',
    'estop': 'formation_ros.convoy.estop:main',
}

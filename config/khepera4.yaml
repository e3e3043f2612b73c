# Khepera IV robot preset (K-Team); used with --params-file after convoy.yaml.
/**:
  ros__parameters:
    axle_length: 0.1054      # m, wheel separation
    max_wheel_speed: 0.8     # m/s, top wheel rim speed
    body_diameter: 0.14      # m

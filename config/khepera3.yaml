# Khepera III robot preset (K-Team); used with --params-file after convoy.yaml.
/**:
  ros__parameters:
    axle_length: 0.0885      # m, wheel separation
    max_wheel_speed: 0.3     # m/s, top wheel rim speed
    body_diameter: 0.13      # m

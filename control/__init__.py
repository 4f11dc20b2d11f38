"""comanip control process: lab backends, estimation, controllers, human models, runtime."""

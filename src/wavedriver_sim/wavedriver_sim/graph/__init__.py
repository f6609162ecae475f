"""The node graph's runtime: manifest, parameters, scenarios, messages, DDS environment, launch, nodes."""

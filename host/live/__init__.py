"""The live Foxglove view: the scene sink (scene) and its WebSocket server (server)."""

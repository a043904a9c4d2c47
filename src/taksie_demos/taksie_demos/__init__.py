"""Teleoperation, episode recording, scripted demonstrations and bag replay."""

"""MuJoCo MJX manipulation scenes, tasks, scripted experts, renderer and demo collection."""

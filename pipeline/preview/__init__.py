"""Stick-figure previews: joint positions drawn as frames (numpy, vectorised) and written to MP4 with ffmpeg."""

"""Clip files: BVH export and re-import, mp4/gif rendering, the ffmpeg pipe."""

"""Test-wide setup: ROS discovery stays on this host; each graph reserves its own domain id."""
import os

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('MPLBACKEND', 'Agg')

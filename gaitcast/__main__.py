from gaitcast.cli import entry

entry()

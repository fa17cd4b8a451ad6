def main(args=None):
    raise SystemExit('node not yet implemented')

import signal,time,os
signal.signal(signal.SIGTERM, lambda *a: open('/tmp/abort_probe/h_term.txt','w').write('got\n'))
while True: time.sleep(0.05)

FAILURES = ()

def plan(*a):
    raise NotImplementedError

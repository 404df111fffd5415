R2H_FAILURES = ()
H2R_FAILURES = ()

def plan_r2h(*a):
    raise NotImplementedError


def plan_h2r(*a):
    raise NotImplementedError

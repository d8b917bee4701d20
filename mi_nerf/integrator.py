import mitsuba as mi
class NerfIntegrator: pass

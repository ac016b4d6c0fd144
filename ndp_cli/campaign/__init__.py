"""Data campaigns as flight plans: designed from a deployment plan (or the paper's pilot style), flown in
the SITL by ``ndp sitl collect`` or on vehicles by ``ndp fly``, and scored by how well their labels cover
the relative states the deployment will visit."""

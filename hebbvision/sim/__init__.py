"""The batched simulator (dynamics + eye + world + renderer + photoreceptors), the one episode runner
that flies it under a policy, and the Lemma 1 check of its ``y_dot``."""

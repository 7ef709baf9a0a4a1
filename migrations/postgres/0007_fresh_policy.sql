-- The `fresh` policy (docs/DESIGN.md "Policies"): maps.policy may also be 'fresh'.
ALTER TABLE maps DROP CONSTRAINT maps_policy_check;
ALTER TABLE maps ADD CONSTRAINT maps_policy_check CHECK (policy IN ('paper', 'hrmapnet', 'fresh'));
